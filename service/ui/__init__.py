"""The page for people at ``/ui`` (docs/guide/ui.md).

``spectator serve`` serves it beside the API: models, versions, tasks and their labels; an
episode viewer (a 2D task's path on its map, any task's features over time with the served
reward, its ensemble spread and the hidden state); the label queue of ``GET /v1/queries``
with one-key returns, ratings and preferences; and live probes of a model.

Holds the router of the page's files (:mod:`.pages`, the files in ``static/``: HTML, CSS and
JavaScript modules, no build step and nothing fetched from elsewhere), and the numbers two of
its API routes answer: a 2D task's map (:mod:`.layout`) and a model's probes
(:mod:`.probe`). It never imports :mod:`spectator.service.api`: the app includes its routers.
"""
