// One stored episode, drawn: a 2D task's path on its map, every feature over time, and,
// when models scored it, the served reward per step (with the members' spread as a band
// for an ensemble: mean ± reward_std) and the hidden state. Used by the episode viewer
// and the labelling view.

import { api, withQuery } from "./api.js";
import { PALETTE, fmt, html, legend, lineChart, mapChart } from "./svg.js";

const MAX_FEATURES = 12;
const layouts = new Map();
const episodes = new Map();

/** The task's map, or null (cached: a task's map never changes). */
export async function layoutOf(task) {
  if (!layouts.has(task)) {
    layouts.set(task, api(`/v1/tasks/${encodeURIComponent(task)}/layout`).then((a) => a.layout));
  }
  return layouts.get(task);
}

/** A stored episode with its observations (cached; labels are re-read with `fresh`). */
export function episodeOf(id, { fresh = false } = {}) {
  if (fresh || !episodes.has(id)) {
    const pending = api(`/v1/episodes/${encodeURIComponent(id)}`);
    pending.catch(() => episodes.delete(id));
    episodes.set(id, pending);
  }
  return episodes.get(id);
}

/** POST /v1/rewards for one trajectory: {rewards, hidden, reward_std?, returns, version}. */
export async function scoreWith(model, version, observations) {
  const answer = await api("/v1/rewards", {
    method: "POST",
    body: { model, version: version ?? undefined, trajectories: [observations] },
  });
  return {
    model: answer.model,
    version: answer.version,
    rewards: answer.rewards[0],
    hidden: answer.hidden[0],
    ret: answer.returns[0],
    std: answer.reward_std ? answer.reward_std[0] : null,
    returnStd: answer.return_std ? answer.return_std[0] : null,
  };
}

export function listEpisodes(task, params = {}) {
  return api(withQuery(`/v1/tasks/${encodeURIComponent(task)}/episodes`, params));
}

function column(rows, j) {
  return rows.map((r) => r[j]);
}

/**
 * Draws `episode` into `container` (replacing what it held). `scored`: [{label, rewards,
 * std?, hidden}] from scoreWith. Returns {setCursor(t), steps}.
 */
export function drawEpisode(container, { episode, layout, scored = [], compact = false }) {
  const obs = episode.observations;
  const names = episode.obs_names || obs[0].map((_, j) => `f${j}`);
  const width = compact ? 290 : 560;
  const views = [];
  const charts = html("div", { class: "charts" });
  const row = html("div", { class: "row" });
  if (layout) {
    const map = mapChart({ layout, points: obs.map((o) => [o[layout.x], o[layout.y]]),
      size: compact ? 220 : 300 });
    views.push(map);
    row.append(html("div", { class: "panel map", "data-testid": "map" }, map.node,
      html("div", { class: "muted caption" }, `${episode.task}: ${layout.note}`)));
  }
  // A wide observation (a user task's) is drawn by its first features only.
  const shown = names.slice(0, MAX_FEATURES);
  const more = names.length > shown.length ? `, the first ${shown.length} of ${names.length}` : "";
  const features = lineChart({
    title: `features (${shown.join(", ")}${more})`,
    series: shown.map((name, j) => ({ label: name, values: column(obs, j) })),
    width,
    height: compact ? 110 : 140,
  });
  views.push(features);
  charts.append(features.node, legend(shown.map((label) => ({ label }))));
  const series = scored.map((s, k) => ({
    label: `${s.label}${s.std ? " (± member std)" : ""}`,
    values: s.rewards,
    band: s.std ? [s.rewards.map((r, i) => r - s.std[i]), s.rewards.map((r, i) => r + s.std[i])] : null,
    color: PALETTE[k % PALETTE.length],
  }));
  if (episode.oracle && !compact) {
    series.push({ label: "oracle", values: episode.oracle.rewards, color: "#111", dashed: true });
  }
  if (series.length) {
    const rewards = lineChart({ title: "reward per step", series, width, height: compact ? 110 : 150 });
    views.push(rewards);
    charts.append(rewards.node, legend(series));
  }
  scored.forEach((s, k) => {
    if (!s.hidden.length || !s.hidden[0].length) return;
    const units = s.hidden[0].length;
    const hidden = lineChart({
      title: `hidden state h of ${s.label} (${units} units)`,
      series: Array.from({ length: units }, (_, j) => ({ label: `h${j}`, values: column(s.hidden, j),
        color: PALETTE[(j + 2 * k) % PALETTE.length] })),
      width,
      height: compact ? 90 : 120,
    });
    views.push(hidden);
    charts.append(hidden.node);
  });
  row.append(html("div", { class: "panel" }, charts));
  container.replaceChildren(row);
  return {
    steps: obs.length,
    setCursor(t) {
      for (const v of views) v.setCursor(t);
    },
  };
}

/** What one step holds, as text: features, each model's reward (± std) and hidden state. */
export function stepReadout(episode, scored, t) {
  const names = episode.obs_names || episode.observations[0].map((_, j) => `f${j}`);
  const lines = [`step ${t} of ${episode.steps}`];
  lines.push(names.map((n, j) => `${n} = ${fmt(episode.observations[t][j])}`).join("  "));
  for (const s of scored) {
    const std = s.std ? ` ± ${fmt(s.std[t])}` : "";
    const h = s.hidden[t] && s.hidden[t].length ? `  h = [${s.hidden[t].slice(0, 6).map((v) => fmt(v, 2)).join(", ")}${s.hidden[t].length > 6 ? ", …" : ""}]` : "";
    lines.push(`${s.label}: reward ${fmt(s.rewards[t])}${std}${h}`);
  }
  if (episode.oracle) lines.push(`oracle: reward ${fmt(episode.oracle.rewards[t])}`);
  return lines.join("\n");
}
