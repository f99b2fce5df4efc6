// Models view: every task with its episodes and labels (by kind and by source), every served
// model with its versions, members and metrics; a model's row opens its versions' details.

import { api } from "./api.js";
import { fmt, html } from "./svg.js";

function sources(bySource) {
  const parts = Object.entries(bySource || {}).map(([s, n]) => `${s} ${n}`);
  return parts.length ? parts.join(", ") : "–";
}

function bySource(counts) {
  const kinds = ["return", "preference", "rating"].filter((k) => Object.keys(counts[k] || {}).length);
  if (!kinds.length) return "–";
  return kinds.map((k) => html("div", {}, html("span", { class: "muted" }, `${k}: `), sources(counts[k])));
}

function metrics(m) {
  const entries = Object.entries(m || {}).filter(([, v]) => typeof v === "number");
  return entries.length ? entries.map(([k, v]) => `${k} ${fmt(v, 4)}`).join("\n") : "–";
}

function tasksTable(tasks) {
  return html("table", { class: "data", "data-testid": "tasks" },
    html("thead", {}, html("tr", {},
      ["task", "D", "episodes", "returns", "preferences", "ratings", "by source", "scale", "models"]
        .map((h) => html("th", {}, h)))),
    html("tbody", {}, tasks.map((t) => html("tr", { "data-task": t.name },
      html("td", {}, html("b", {}, t.name), t.builtin ? html("span", { class: "muted" }, " built in") : ""),
      html("td", { class: "num" }, t.obs_dim),
      html("td", { class: "num" }, t.episodes),
      html("td", { class: "num" }, t.labels.return),
      html("td", { class: "num" }, t.labels.preference),
      html("td", { class: "num" }, t.labels.rating),
      html("td", {}, bySource(t.by_source)),
      html("td", {}, t.scale.join(" < ")),
      html("td", {}, t.models.join(", ") || "–")))));
}

function modelsTable(models, onPick) {
  return html("table", { class: "data", "data-testid": "models" },
    html("thead", {}, html("tr", {},
      ["model", "task", "arch", "versions", "members", "hidden", "features", "metrics (latest)"]
        .map((h) => html("th", {}, h)))),
    html("tbody", {}, models.map((m) => html("tr", { "data-model": m.name, onclick: () => onPick(m.name) },
      html("td", {}, html("button", { type: "button", class: "link" }, m.name)),
      html("td", {}, m.task),
      html("td", {}, m.arch),
      html("td", {}, `${m.versions.join(", ")} (latest ${m.latest})`),
      html("td", { class: "num" }, m.members > 1 ? `ensemble of ${m.members}` : "1"),
      html("td", { class: "num" }, m.hidden_size),
      html("td", {}, (m.obs_names || []).join(", ") || m.obs_dim),
      html("td", { class: "readout" }, metrics(m.metrics))))));
}

function detail(answer) {
  return html("div", { class: "panel", "data-testid": "model-detail" },
    html("h3", {}, answer.name),
    html("table", { class: "data" },
      html("thead", {}, html("tr", {},
        ["version", "created", "members", "hidden", "parameters", "seed", "normaliser", "metrics", "content hash"]
          .map((h) => html("th", {}, h)))),
      html("tbody", {}, answer.versions.map((v) => html("tr", {},
        html("td", { class: "num" }, v.version),
        html("td", {}, v.created_at || "–"),
        html("td", { class: "num" }, v.members),
        html("td", { class: "num" }, v.hidden_size),
        html("td", { class: "num" }, v.parameters ?? "–"),
        html("td", { class: "num" }, v.seed ?? "–"),
        html("td", {}, v.normaliser),
        html("td", { class: "readout" }, metrics(v.metrics)),
        html("td", { class: "muted", title: v.content_hash || "" }, (v.content_hash || "").replace(/^sha256:/, "").slice(0, 12)))))));
}

export async function showModels(main, params) {
  const [models, tasks] = await Promise.all([api("/v1/models"), api("/v1/tasks")]);
  const detailBox = html("div", {});
  const pick = async (name) => {
    detailBox.replaceChildren(html("p", { class: "muted" }, `loading ${name} …`));
    detailBox.replaceChildren(detail(await api(`/v1/models/${encodeURIComponent(name)}`)));
  };
  main.replaceChildren(
    html("h2", {}, "Tasks and their labels"),
    tasksTable(tasks.tasks),
    html("h2", {}, `Served models `, html("span", { class: "muted" }, `from ${models.directory}`)),
    models.models.length ? modelsTable(models.models, pick) : html("p", { class: "warn" }, "no models served: put checkpoints under the models directory"),
    detailBox,
  );
  if (params.model) await pick(params.model);
}
