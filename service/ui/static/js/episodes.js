// Episode viewer: pick a task's stored episode and a model (two versions to compare); the
// episode is scored by POST /v1/rewards and drawn (path on the map, features, reward with
// the ensemble's band, hidden state); a slider and the arrow keys scrub through its steps.

import { api } from "./api.js";
import { drawEpisode, episodeOf, layoutOf, listEpisodes, scoreWith, stepReadout } from "./episode.js";
import { errorBox, fmt, html } from "./svg.js";
import { setParams } from "./route.js";

function select(name, options, value, onchange) {
  const node = html("select", { name, "data-testid": name, onchange: () => onchange(node.value) },
    options.map(([v, label]) => html("option", { value: v, selected: v === value }, label)));
  return node;
}

function labelSummary(labels) {
  const parts = [];
  if (labels.return) parts.push(`return ${fmt(labels.return.value)} (${labels.return.source})`);
  if (labels.rating) parts.push(`rated ${labels.rating.rating} (${labels.rating.source})`);
  if (labels.preferences) parts.push(`${labels.preferences} preference${labels.preferences > 1 ? "s" : ""}`);
  return parts.join(", ") || "unlabelled";
}

export async function showEpisodes(main, params, keys) {
  const { tasks } = await api("/v1/tasks");
  const withEpisodes = tasks.filter((t) => t.episodes > 0);
  if (!withEpisodes.length) {
    main.replaceChildren(html("p", { class: "warn" }, "No stored episodes yet: POST /v1/episodes (or record: true sessions) stores some."));
    return;
  }
  const state = { ...params };
  if (!withEpisodes.some((t) => t.name === state.task)) state.task = withEpisodes[0].name;
  const task = tasks.find((t) => t.name === state.task);
  const [{ models }, listing, layout] = await Promise.all([
    api("/v1/models"), listEpisodes(state.task, { limit: 500 }), layoutOf(state.task)]);
  const taskModels = models.filter((m) => m.task === state.task);
  const ids = listing.items.map((e) => e.episode_id);
  const options = listing.items.map((e) => [e.episode_id, `${e.episode_id} · ${e.steps} steps · ${labelSummary(e.labels)}`]);
  if (state.episode && !ids.includes(state.episode)) {
    options.unshift([state.episode, `${state.episode} (older than the ${ids.length} listed)`]); // named in the URL
  } else if (!ids.includes(state.episode)) state.episode = ids[0];
  const model = taskModels.find((m) => m.name === state.model) || taskModels[0] || null;
  state.model = model ? model.name : "";
  if (model) {
    if (!model.versions.includes(Number(state.a))) state.a = String(model.latest);
    if (state.b && !model.versions.includes(Number(state.b))) state.b = "";
  }
  setParams("episodes", state, main);

  const rerender = (change) => showEpisodes(main, { ...state, ...change }, keys).catch((e) => main.replaceChildren(errorBox(e)));
  const controls = html("div", { class: "controls" },
    html("label", {}, "task", select("task", withEpisodes.map((t) => [t.name, `${t.name} (${t.episodes})`]), state.task,
      (v) => rerender({ task: v, episode: "", model: "", a: "", b: "" }))),
    html("label", {}, `episode (${listing.total}, newest first)`, select("episode", options, state.episode,
      (v) => rerender({ episode: v }))),
    html("label", {}, "model", select("model", [["", "none"], ...taskModels.map((m) => [m.name, m.name])], state.model,
      (v) => rerender({ model: v, a: "", b: "" }))),
    model ? html("label", {}, "version", select("a", model.versions.map((v) => [String(v), `v${v}`]), state.a, (v) => rerender({ a: v }))) : "",
    model ? html("label", {}, "compare with", select("b", [["", "none"], ...model.versions.map((v) => [String(v), `v${v}`])], state.b || "",
      (v) => rerender({ b: v }))) : "",
  );
  const slider = html("input", { type: "range", min: 0, max: 0, value: 0, "data-testid": "scrub", "aria-label": "step" });
  const readout = html("div", { class: "readout panel", "data-testid": "readout" });
  const plot = html("div", { "data-testid": "episode-plot" }, html("p", { class: "muted" }, "loading …"));
  const info = html("p", { class: "muted" });
  main.replaceChildren(html("h2", {}, "Episodes"), controls, info, plot, html("div", { class: "panel" }, slider), readout);

  const episode = await episodeOf(state.episode, { fresh: true });
  const runs = [];
  if (model) {
    runs.push(scoreWith(model.name, Number(state.a), episode.observations).then((s) => ({ ...s, label: `${model.name}@${s.version}` })));
    if (state.b && state.b !== state.a) {
      runs.push(scoreWith(model.name, Number(state.b), episode.observations).then((s) => ({ ...s, label: `${model.name}@${s.version}` })));
    }
  }
  const scored = await Promise.all(runs);
  info.textContent = `${episode.episode_id}: ${episode.steps} steps from ${episode.source}, ${labelSummary(episode.labels)}` +
    scored.map((s) => `; ${s.label} predicts return ${fmt(s.ret)}${s.returnStd !== null ? ` ± ${fmt(s.returnStd)}` : ""}`).join("") +
    (task && !task.models.length ? "; no model of this task is served" : "");
  const view = drawEpisode(plot, { episode, layout, scored });
  slider.max = String(view.steps - 1);
  const go = (t) => {
    const step = Math.max(0, Math.min(view.steps - 1, t));
    slider.value = String(step);
    view.setCursor(step);
    readout.textContent = stepReadout(episode, scored, step);
  };
  slider.addEventListener("input", () => go(Number(slider.value)));
  go(0);
  plot.dataset.drawn = episode.episode_id;

  const at = ids.indexOf(state.episode);
  keys({
    ArrowRight: (e) => go(Number(slider.value) + (e.shiftKey ? 10 : 1)),
    ArrowLeft: (e) => go(Number(slider.value) - (e.shiftKey ? 10 : 1)),
    Home: () => go(0),
    End: () => go(view.steps - 1),
    "]": () => at + 1 < ids.length && rerender({ episode: ids[at + 1] }),
    "[": () => at > 0 && rerender({ episode: ids[at - 1] }),
  });
}
