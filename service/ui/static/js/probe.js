// Probe view: what a served model learnt (Early et al. 2022, appendix G), computed live by
// GET /v1/models/{name}/probe: the predicted reward over the plane after each scripted
// context prefix (and an ensemble's member spread there), and the hidden state along the
// scripted probe trajectories with the model's and the oracle's rewards.

import { api } from "./api.js";
import { layoutOf } from "./episode.js";
import { PALETTE, diverging, errorBox, fmt, heatMap, html, legend, lineChart, phasePlot, sequential } from "./svg.js";
import { setParams } from "./route.js";

const PROBED = new Set(["timer", "moving", "key", "charger", "lunar_lander"]);

function colourBar(lo, hi, colour) {
  const bar = html("div", { class: "legend" });
  for (let k = 0; k <= 8; k++) {
    const v = lo + ((hi - lo) * k) / 8;
    const swatch = html("span", { class: "swatch" });
    swatch.style.background = colour(v);
    bar.append(html("span", {}, swatch, fmt(v, 2)));
  }
  return bar;
}

export async function showProbe(main, params) {
  const { models } = await api("/v1/models");
  const probed = models.filter((m) => PROBED.has(m.task));
  if (!probed.length) {
    main.replaceChildren(html("p", { class: "warn" }, "No served model of a task with scripted probes (timer, moving, key, charger, lunar_lander)."));
    return;
  }
  const chosen = probed.find((m) => m.name === params.model) || probed.find((m) => m.name === "key-csc") || probed[0];
  const version = chosen.versions.includes(Number(params.version)) ? Number(params.version) : chosen.latest;
  setParams("probe", { model: chosen.name, version }, main);
  const rerender = (change) => showProbe(main, { model: chosen.name, version, ...change }).catch((e) => main.replaceChildren(errorBox(e)));
  const controls = html("div", { class: "controls" },
    html("label", {}, "model", html("select", { name: "model", "data-testid": "model", onchange: (e) => rerender({ model: e.target.value, version: "" }) },
      probed.map((m) => html("option", { value: m.name, selected: m.name === chosen.name }, m.name)))),
    html("label", {}, "version", html("select", { name: "version", "data-testid": "version", onchange: (e) => rerender({ version: e.target.value }) },
      chosen.versions.map((v) => html("option", { value: v, selected: v === version }, `v${v}`)))));
  const body = html("div", { "data-testid": "probe" }, html("p", { class: "muted" }, `probing ${chosen.name}@${version} …`));
  main.replaceChildren(html("h2", {}, "Probe"), controls, body);

  const [probe, layout] = await Promise.all([api(`/v1/models/${encodeURIComponent(`${chosen.name}@${version}`)}/probe`), layoutOf(chosen.task)]);
  const zones = layout ? layout.zones.filter((z) => z.kind !== "spawn") : [];
  const vmax = Math.max(1e-9, ...probe.contexts.flatMap((c) => c.rewards.flat().map(Math.abs)));
  const maps = html("div", { class: "row" }, probe.contexts.map((c) => html("div", { class: "panel" },
    heatMap({ grid: c.rewards, extent: probe.extent, colour: (v) => diverging(v / vmax), title: `${c.name} (after ${c.prefix_steps} steps)`, zones }))));
  const parts = [
    html("h3", {}, `Predicted reward for the next step, per hidden context (${probe.grid} × ${probe.grid} grid; x → , y ↑)`),
    maps, colourBar(-vmax, vmax, (v) => diverging(v / vmax)),
  ];
  if (probe.contexts[0].reward_std) {
    const smax = Math.max(1e-9, ...probe.contexts.flatMap((c) => c.reward_std.flat()));
    parts.push(html("h3", {}, `Members' spread (std) of that reward, ${probe.members} members`),
      html("div", { class: "row" }, probe.contexts.map((c) => html("div", { class: "panel" },
        heatMap({ grid: c.reward_std, extent: probe.extent, colour: (v) => sequential(v / smax), title: c.name, zones })))),
      colourBar(0, smax, (v) => sequential(v / smax)));
  }
  const members = probe.members;
  const unit = probe.hidden_size / members;
  parts.push(html("h3", {}, unit >= 2
    ? `Hidden state (h₁, h₂${members > 1 ? " of each member" : ""}) along the scripted probes, light to dark over time`
    : "Rewards along the scripted probes (this model has no 2-d hidden state to draw)"));
  parts.push(html("div", { class: "row" }, probe.probes.map((p) => {
    const tracks = [];
    if (unit >= 2) {
      for (let k = 0; k < members; k++) tracks.push({ points: p.hidden.map((h) => [h[k * unit], h[k * unit + 1]]), color: PALETTE[k % PALETTE.length] });
    }
    const series = [{ label: "model", values: p.rewards, color: PALETTE[4],
      band: p.reward_std ? [p.rewards.map((r, i) => r - p.reward_std[i]), p.rewards.map((r, i) => r + p.reward_std[i])] : null },
    { label: "oracle", values: p.oracle, color: "#111", dashed: true }];
    return html("div", { class: "panel" },
      tracks.length ? phasePlot({ tracks, title: p.name, size: 200 }) : html("h3", {}, p.name),
      lineChart({ series, width: 240, height: 110, title: "reward", cursor: false }).node, legend(series));
  })));
  body.replaceChildren(...parts);
  body.dataset.drawn = `${probe.model}@${probe.version}`;
}
