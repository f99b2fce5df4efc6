// Loop view: an online loop (spectator loop) as it runs, from GET /v1/loops and
// GET /v1/loops/{name}: its header (task, kind, labeller, steps, labels, versions), the labels
// used against the environment steps, the agent's return per episode (the true one and the
// served one, each with its moving mean) with a marker at each version, and the versions and
// retrains with the gate's figures. Redrawn every 5 s while the loop runs and the view is open.

import { api } from "./api.js";
import { PALETTE, errorBox, fmt, fmtSteps, html, legend, xyChart } from "./svg.js";
import { setParams } from "./route.js";

export const REFRESH_MS = 5000;

// The gate's figures in this order first; any others after them, as the loop wrote them.
const GATE_ORDER = ["metric", "bags", "current_version", "current", "candidate", "threshold", "tolerance", "passed"];

let timer = null;

function stopPolling() {
  if (timer !== null) clearTimeout(timer);
  timer = null;
}

function ago(seconds) {
  if (seconds === null || seconds === undefined) return "never";
  if (seconds < 90) return `${Math.round(seconds)} s ago`;
  if (seconds < 5400) return `${Math.round(seconds / 60)} min ago`;
  return `${(seconds / 3600).toFixed(1)} h ago`;
}

function count(value, total) {
  const v = (value ?? 0).toLocaleString("en");
  return total ? `${v} / ${total.toLocaleString("en")}` : v;
}

function cell(value) {
  if (value === null || value === undefined) return "–";
  if (typeof value === "number") return Number.isInteger(value) ? String(value) : String(Number(value.toPrecision(4)));
  if (typeof value === "boolean") return value ? "yes" : "no";
  return String(value);
}

function loopsTable(loops, current) {
  return html("table", { class: "data", "data-testid": "loops" },
    html("thead", {}, html("tr", {},
      ["loop", "task", "kind", "labeller", "status", "steps", "labels", "versions", "return (last 20)"].map((h) => html("th", {}, h)))),
    html("tbody", {}, loops.map((l) => html("tr", { "data-loop": l.name, class: l.name === current ? "selected" : "" },
      html("td", {}, html("a", { href: `#/loops?loop=${encodeURIComponent(l.name)}` }, l.name)),
      html("td", {}, l.task || "–"),
      html("td", {}, l.kind || "–"),
      html("td", {}, l.labeller || "–"),
      html("td", {}, l.status),
      html("td", { class: "num" }, count(l.env_steps, l.env_steps_target)),
      html("td", { class: "num" }, count(l.labels, l.budget)),
      html("td", {}, l.versions.map((v) => `v${v}`).join(", ") || "–"),
      html("td", { class: "num" }, fmt(l.mean_env_return))))));
}

function header(loop, done) {
  const share = loop.env_steps_target ? ` (${Math.round((100 * loop.env_steps) / loop.env_steps_target)} %)` : "";
  const status = loop.status === "running"
    ? html("span", { class: "ok" }, `running · updated ${ago(loop.idle_s)}${loop.idle_s > 600 ? " (stopped without finishing? it resumes when run again)" : ""}`)
    : loop.status === "finished" ? html("span", { class: "muted" }, "finished") : html("span", { class: "warn" }, "not started yet");
  const facts = [
    ["task", loop.task], ["kind", loop.kind], ["labeller", loop.labeller], ["model", loop.model], ["agent", loop.algo],
    ["steps", `${count(loop.env_steps, loop.env_steps_target)}${share}`],
    ["labels", count(loop.labels, loop.budget)],
    ["episodes", count(loop.episodes)],
    ["versions", loop.versions.length ? loop.versions.map((v) => `v${v}`).join(", ") : "none yet"],
    ["return (last 20)", fmt(loop.mean_env_return)],
  ];
  const summary = done
    ? html("p", { class: "muted", "data-testid": "loop-done" },
      `done at ${fmtSteps(done.env_steps ?? loop.env_steps)} steps: ${done.labels ?? loop.labels} labels, ${done.episodes ?? loop.episodes} episodes, ` +
      `versions ${(done.versions || []).map((v) => `v${v}`).join(", ") || "none"}, return of the last episodes ${fmt(done.mean_env_return)}`)
    : "";
  return html("div", { class: "panel loop-header", "data-testid": "loop-header", "data-status": loop.status },
    html("h3", {}, loop.name, " ", status),
    html("div", { class: "facts" }, facts.map(([k, v]) => html("span", {}, html("span", { class: "muted" }, `${k} `), v ?? "–"))),
    html("p", { class: "muted" }, loop.directory),
    summary);
}

function markersOf(versions) {
  return versions.filter((v) => v.at_env_steps !== null).map((v) => ({ x: v.at_env_steps, label: `v${v.version}` }));
}

function xDomainOf(series) {
  const reached = Math.max(series.loop.env_steps, ...series.episodes.env_steps, ...series.labels.map((r) => r.env_steps));
  return [0, Math.max(1, reached, series.loop.env_steps_target || 0)];
}

function labelsChart(series) {
  const rounds = series.labels;
  const xs = rounds.map((r) => r.env_steps);
  const ys = rounds.map((r) => r.labels);
  if (series.done && series.done.labels !== undefined && series.done.env_steps !== undefined) {
    xs.push(series.done.env_steps);
    ys.push(series.done.labels);
  }
  const budget = series.loop.budget;
  const lines = [{ label: "labels used", xs, ys, color: PALETTE[0], step: true, width: 1.8, key: "labels" }];
  return html("div", { class: "panel", "data-testid": "loop-labels", "data-rounds": rounds.length },
    xyChart({
      series: lines, title: "Labels used against environment steps", xDomain: xDomainOf(series), yFrom: 0,
      markers: markersOf(series.versions), hlines: budget ? [{ y: budget, label: `budget ${budget}` }] : [],
    }),
    rounds.length ? "" : html("p", { class: "muted" }, "no labelling round yet"));
}

function returnsChart(series) {
  const e = series.episodes;
  const served = series.loop.kind === "return" ? {} : { axis: "right" }; // another scale than the task's return
  const lines = [
    { label: "true return", xs: e.env_steps, ys: e.env_return, color: PALETTE[1], opacity: 0.3, width: 1, key: "env_return" },
    { label: "served return", xs: e.env_steps, ys: e.served_return, color: PALETTE[0], opacity: 0.3, width: 1, key: "served_return", ...served },
    { label: `true return, mean of ${e.mean_over}`, xs: e.env_steps, ys: e.env_return_mean, color: PALETTE[1], width: 2, key: "env_return_mean" },
    { label: `served return, mean of ${e.mean_over}`, xs: e.env_steps, ys: e.served_return_mean, color: PALETTE[0], width: 2, key: "served_return_mean", ...served },
  ];
  const noTrue = e.total > 0 && e.env_return.every((v) => v === null);
  const note = [
    `${e.total.toLocaleString("en")} episodes`,
    e.every > 1 ? `, every ${e.every}th drawn` : "",
    served.axis ? "; the served return on the right-hand scale" : "",
    noTrue ? "; no true return (a task without an oracle)" : "",
  ].join("");
  return html("div", { class: "panel", "data-testid": "loop-returns", "data-episodes": e.total },
    xyChart({ series: lines, title: "The agent's return per episode", xDomain: xDomainOf(series), markers: markersOf(series.versions) }),
    legend(lines.filter((_, k) => k >= 2).concat([{ label: "faint: each episode", color: "#c8ccd0" }])),
    html("p", { class: "muted" }, e.total ? note : "no finished episode yet"));
}

function gateKeys(rows) {
  const keys = new Set();
  for (const row of rows) for (const k of Object.keys(row.gate || {})) keys.add(k);
  const ordered = GATE_ORDER.filter((k) => keys.has(k));
  return ordered.concat([...keys].filter((k) => !GATE_ORDER.includes(k)).sort());
}

// A long text figure (the gate's split) the same in every row: said once under the table.
function sharedTexts(rows, keys) {
  const shared = {};
  for (const k of keys) {
    const values = new Set(rows.map((r) => (r.gate || {})[k]));
    const [only] = values;
    if (values.size === 1 && typeof only === "string" && only.length > 24) shared[k] = only;
  }
  return shared;
}

// Two header rows: the gate's figures grouped under "gate", the other columns spanning both.
function gateHead(before, keys, after) {
  const spanning = (names) => names.map((h) => html("th", { rowspan: keys.length ? 2 : 1 }, h));
  return html("thead", {},
    html("tr", {}, spanning(before), keys.length ? html("th", { colspan: keys.length, class: "group" }, "the gate's figures") : "", spanning(after)),
    keys.length ? html("tr", {}, keys.map((k) => html("th", {}, k.replaceAll("_", " ")))) : "");
}

function gateCells(row, keys) {
  return keys.map((k) => {
    const v = (row.gate || {})[k];
    const attrs = { class: typeof v === "number" ? "num" : "" };
    if (k === "passed" && typeof v === "boolean") attrs.class = v ? "ok" : "error";
    return html("td", attrs, cell(v));
  });
}

function versionsTable(series) {
  const rows = series.versions;
  if (!rows.length) return html("p", { class: "muted", "data-testid": "loop-versions" }, "no version published yet");
  const keys = gateKeys(rows);
  const shared = sharedTexts(rows, keys);
  const shown = keys.filter((k) => !(k in shared));
  const buffer = (r) => !r ? "–" : `${r.event === "relabel" ? "relabelled" : "measured"} ${cell(r.transitions)} transitions` +
    (typeof r.reward_change === "number" ? ` (reward Δ ${fmt(r.reward_change)})` : "");
  return html("div", {},
    html("table", { class: "data", "data-testid": "loop-versions" },
      gateHead(["version", "at step", "labels", "retrain s"], shown, ["replay buffer"]),
      html("tbody", {}, rows.map((v) => html("tr", { "data-version": v.version },
        html("td", {}, html("b", {}, `v${v.version}`)),
        html("td", { class: "num" }, cell(v.at_env_steps)),
        html("td", { class: "num" }, cell(v.labels)),
        html("td", { class: "num" }, cell(v.seconds)),
        gateCells(v, shown),
        html("td", {}, buffer(v.relabel)))))),
    Object.entries(shared).map(([k, v]) => html("p", { class: "muted" }, `gate ${k}: ${v}`)));
}

function retrainsTable(series) {
  const rows = series.retrains;
  if (!rows.length) return html("p", { class: "muted", "data-testid": "loop-retrains" }, "no retrain finished yet");
  const keys = gateKeys(rows);
  const shown = keys.filter((k) => !(k in sharedTexts(rows, keys)));
  return html("table", { class: "data", "data-testid": "loop-retrains" },
    gateHead(["at step", "labels", "status", "version", "seconds"], shown, ["message"]),
    html("tbody", {}, rows.map((r) => html("tr", { "data-status": r.status || "" },
      html("td", { class: "num" }, cell(r.env_steps)),
      html("td", { class: "num" }, cell(r.labels)),
      html("td", { class: r.status === "published" ? "ok" : r.status === "failed" ? "error" : "warn" }, cell(r.status)),
      html("td", {}, r.version ? `v${r.version}` : "–"),
      html("td", { class: "num" }, cell(r.seconds)),
      gateCells(r, shown),
      html("td", { class: "muted" }, cell(r.message))))));
}

function drawLoop(body, series) {
  body.replaceChildren(
    header(series.loop, series.done),
    html("div", { class: "row" }, labelsChart(series), returnsChart(series)),
    html("h3", {}, "Versions, with the gate's figures"),
    versionsTable(series),
    html("h3", {}, "Retrains"),
    retrainsTable(series),
  );
  body.dataset.drawn = series.loop.name;
  body.dataset.episodes = String(series.episodes.total);
  body.dataset.rounds = String(series.labels.length);
  body.dataset.versions = String(series.versions.length);
  body.dataset.status = series.loop.status;
}

function emptyState() {
  return html("div", { class: "panel", "data-testid": "no-loops" },
    html("p", {}, "This server shows no online loop."),
    html("p", { class: "muted" },
      "Run one with ", html("code", {}, "spectator loop --task key --dir loops/key"),
      ": the loop's own server shows it (the loop prints its address, …/ui#/loops). Or show a loop's folder on a server of yours with ",
      html("code", {}, "spectator serve --loop DIR"), " (repeatable; ", html("code", {}, "SPECTATOR_LOOPS"), ")."));
}

export async function showLoops(main, params) {
  stopPolling();
  const { loops } = await api("/v1/loops");
  if (!loops.length) {
    main.replaceChildren(html("h2", {}, "Loop"), emptyState());
    return;
  }
  const chosen = loops.find((l) => l.name === params.loop) || loops.find((l) => l.status === "running") || loops[0];
  setParams("loops", { loop: chosen.name }, main);
  const body = html("div", { "data-testid": "loop" }, html("p", { class: "muted" }, `loading ${chosen.name} …`));
  main.replaceChildren(html("h2", {}, "Loop"), loops.length > 1 ? loopsTable(loops, chosen.name) : "", body);
  const path = `/v1/loops/${encodeURIComponent(chosen.name)}`;
  drawLoop(body, await api(path));

  // Polling: only while this view shows this loop, and while it runs (or has not started).
  const poll = async () => {
    timer = null;
    if (!body.isConnected) return;
    try {
      const series = await api(path);
      if (!body.isConnected) return;
      drawLoop(body, series);
      if (series.loop.status !== "finished") timer = setTimeout(poll, REFRESH_MS);
    } catch (error) {
      if (!body.isConnected || error.status === 401) return;
      for (const old of body.querySelectorAll(":scope > .error")) old.remove();
      body.prepend(errorBox(error));
      timer = setTimeout(poll, REFRESH_MS);
    }
  };
  if (body.dataset.status !== "finished") timer = setTimeout(poll, REFRESH_MS);
}
