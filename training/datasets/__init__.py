"""Class-balanced MIL datasets: generation, the ``.npz`` + JSON format, splits (no torch).

Holds:
- :class:`Dataset`, :func:`load_dataset`, :func:`save_dataset`, :func:`sidecar_path`,
  :func:`split_indices` (seeded 80/10/10), :class:`DatasetError`.
- :func:`generate_dataset` (any task, by name), :func:`default_path`, :func:`code_revision`.
- :class:`OutcomeSpace`, :data:`OUTCOME_SPACES`, :func:`get_outcome_space`,
  :func:`accept_under_caps`: the outcome classes and caps of Early et al. 2022, appendix E.2.
- :func:`random_walks`, :func:`generate_nav_bags`: 2D random-action rollouts.
- :func:`generate_lunar_bags`, :func:`fly_episode`, :func:`sample_plan`,
  :class:`ScriptedPilot`: Lunar Lander flown by scripted pilots.
- :func:`class_histogram`, :func:`return_statistics`, :func:`format_summary`.
- :class:`GenerationError`.
"""

from spectator.training.datasets.dataset import (
    Dataset,
    DatasetError,
    GeneratedBags,
    load_dataset,
    save_dataset,
    sidecar_path,
    split_indices,
)
from spectator.training.datasets.generate import code_revision, default_path, generate_dataset
from spectator.training.datasets.lunar_controller import LanderPlan, Leg, ScriptedPilot, sample_plan
from spectator.training.datasets.lunar_generation import (
    REALISABLE_CLASSES,
    fly_episode,
    generate_lunar_bags,
)
from spectator.training.datasets.nav_generation import (
    GenerationError,
    generate_nav_bags,
    random_walks,
)
from spectator.training.datasets.outcomes import (
    OUTCOME_SPACES,
    OutcomeSpace,
    accept_under_caps,
    get_outcome_space,
)
from spectator.training.datasets.summary import class_histogram, format_summary, return_statistics

__all__ = [
    "OUTCOME_SPACES",
    "REALISABLE_CLASSES",
    "Dataset",
    "DatasetError",
    "GeneratedBags",
    "GenerationError",
    "LanderPlan",
    "Leg",
    "OutcomeSpace",
    "ScriptedPilot",
    "accept_under_caps",
    "class_histogram",
    "code_revision",
    "default_path",
    "fly_episode",
    "format_summary",
    "generate_dataset",
    "generate_lunar_bags",
    "generate_nav_bags",
    "get_outcome_space",
    "load_dataset",
    "random_walks",
    "return_statistics",
    "sample_plan",
    "save_dataset",
    "sidecar_path",
    "split_indices",
]
