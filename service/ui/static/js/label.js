// Labelling: the queue from GET /v1/queries (the stored episodes, or pairs, an ensemble's
// members disagree on most; drawn at random where the task has no ensemble served), one
// proposal drawn at a time, labelled with one key press or click: a return (type it, Enter),
// a rating (1 … 9 on the task's scale) or a preference (a, b, t). Every answer the API gives
// is shown as stored. Submitting the same label again is harmless: returns and ratings are
// idempotent by episode, preferences by an id made from the pair and the labeller.
//
// Timing: each label's key press to the next proposal drawn is recorded as a
// performance.measure named "spectator:label-to-drawn" (benchmarks/ui_label_flow.py).

import { api, withQuery } from "./api.js";
import { drawEpisode, episodeOf, layoutOf } from "./episode.js";
import { errorBox, html } from "./svg.js";
import { setParams } from "./route.js";

const SOURCE_KEY = "spectator-source";
const SOURCE = /^[A-Za-z0-9][A-Za-z0-9_.:-]{0,63}$/;
const KINDS = { return: "a return", rating: "a rating", preference: "a preference" };

/** Two FNV-1a hashes of `text`, as 16 hex digits: a stable id for a (pair, labeller). */
function hash64(text) {
  let a = 0x811c9dc5;
  let b = 0x01000193 ^ 0x5bd1e995;
  for (let i = 0; i < text.length; i++) {
    const c = text.charCodeAt(i);
    a = Math.imul(a ^ c, 0x01000193) >>> 0;
    b = Math.imul(b ^ c, 0x01000197) >>> 0;
  }
  return a.toString(16).padStart(8, "0") + b.toString(16).padStart(8, "0");
}

export function preferenceId(task, a, b, source) {
  return `ui-${hash64(`${task}\u0000${a}\u0000${b}\u0000${source}`)}`;
}

function itemKey(item) {
  return item.episode_id ?? `${item.a}|${item.b}`;
}

export async function showLabel(main, params, keys) {
  const [{ tasks }, { models }] = await Promise.all([api("/v1/tasks"), api("/v1/models")]);
  const withEpisodes = tasks.filter((t) => t.episodes > 0);
  if (!withEpisodes.length) {
    main.replaceChildren(html("p", { class: "warn" }, "No stored episodes to label: POST /v1/episodes stores some."));
    return;
  }
  const state = { task: params.task, kind: KINDS[params.kind] ? params.kind : "return" };
  if (!withEpisodes.some((t) => t.name === state.task)) state.task = withEpisodes[0].name;
  setParams("label", state, main);
  const task = tasks.find((t) => t.name === state.task);
  const layout = await layoutOf(state.task);
  let source = localStorage.getItem(SOURCE_KEY) || "ui";

  const rerender = (change) => showLabel(main, { ...state, ...change }, keys).catch((e) => main.replaceChildren(errorBox(e)));
  const sourceInput = html("input", { name: "source", value: source, size: 12, "data-testid": "source",
    onchange: () => {
      if (SOURCE.test(sourceInput.value)) {
        source = sourceInput.value;
        localStorage.setItem(SOURCE_KEY, source);
        sourceInput.classList.remove("error");
      } else sourceInput.classList.add("error");
    } });
  const controls = html("div", { class: "controls" },
    html("label", {}, "task", html("select", { name: "task", "data-testid": "task", onchange: (e) => rerender({ task: e.target.value }) },
      withEpisodes.map((t) => html("option", { value: t.name, selected: t.name === state.task }, `${t.name} (${t.episodes})`)))),
    html("label", {}, "label with", html("select", { name: "kind", "data-testid": "kind", onchange: (e) => rerender({ kind: e.target.value }) },
      Object.entries(KINDS).map(([k, text]) => html("option", { value: k, selected: k === state.kind }, text)))),
    html("label", {}, "labeller (source)", sourceInput),
  );
  const queueList = html("ol", { class: "queue", "data-testid": "queue" });
  const queueNote = html("p", { class: "muted" });
  const stored = html("div", { class: "stored panel", "data-testid": "stored", "data-empty": "1" }, "Nothing submitted yet.");
  const log = (node) => {
    if (stored.dataset.empty) {
      stored.replaceChildren();
      delete stored.dataset.empty;
    }
    stored.prepend(node);
  };
  const form = html("div", { "data-testid": "label-form" });
  const plot = html("div", { "data-testid": "label-plot" });
  main.replaceChildren(html("h2", {}, `Label ${state.task} with ${KINDS[state.kind]}`), controls,
    html("div", { class: "row" },
      html("div", { class: "side" }, html("h3", {}, "Queue"), queueNote, queueList,
        html("h3", {}, "Stored"), stored),
      html("div", {}, form, plot)));

  let queue = [];
  let current = -1;
  const done = new Map();
  let pressedAt = null;

  async function loadQueue() {
    queueNote.textContent = "asking GET /v1/queries …";
    const ask = { task: state.task, kind: state.kind, n: 20 };
    let answer;
    if (!models.some((m) => m.task === state.task && m.members > 1)) {
      answer = await api(withQuery("/v1/queries", { ...ask, strategy: "random" }));
    } else {
      try {
        answer = await api(withQuery("/v1/queries", ask));
      } catch (error) {
        if (error.slug !== "no-ensemble") throw error; // retired since the page asked
        answer = await api(withQuery("/v1/queries", { ...ask, strategy: "random" }));
      }
    }
    queue = answer.items;
    queueNote.textContent = answer.strategy === "random"
      ? `${answer.unlabelled} unlabelled; drawn at random (no ensemble of ${state.task} is served)`
      : `${answer.unlabelled} unlabelled; by the disagreement of ${answer.model}@${answer.version}`;
    queueList.replaceChildren(...queue.map((item, i) => html("li", { "data-key": itemKey(item), onclick: () => show(i) },
      item.episode_id ?? `${item.a} vs ${item.b}`, item.score !== null ? html("span", { class: "muted" }, ` ${item.score.toFixed(3)}`) : "")));
    for (const item of queue) if (item.episode_id) episodeOf(item.episode_id);
    return queue.length;
  }

  function prefetch(i) {
    const item = queue[i];
    if (!item) return;
    for (const id of item.episode_id ? [item.episode_id] : [item.a, item.b]) episodeOf(id);
  }

  function show(i) {
    return drawItem(i).catch((e) => plot.replaceChildren(errorBox(e)));
  }

  async function drawItem(i) {
    current = i;
    [...queueList.children].forEach((li, k) => li.classList.toggle("current", k === i));
    const item = queue[i];
    if (!item) {
      plot.replaceChildren(html("p", { class: "ok" }, "The queue is done: press r for more."));
      form.replaceChildren();
      plot.dataset.drawn = "";
      return;
    }
    drawForm(item);
    if (item.episode_id) {
      const episode = await episodeOf(item.episode_id);
      if (current !== i) return;
      const box = html("div", { class: "panel" }, html("h3", {}, episode.episode_id), html("div", {}));
      plot.replaceChildren(box);
      drawEpisode(box.lastChild, { episode, layout, compact: true });
    } else {
      const [a, b] = await Promise.all([episodeOf(item.a), episodeOf(item.b)]);
      if (current !== i) return;
      const side = (ep, name) => {
        const box = html("div", { class: "panel", "data-side": name }, html("h3", {}, `${name.toUpperCase()}: ${ep.episode_id}`), html("div", {}));
        drawEpisode(box.lastChild, { episode: ep, layout, compact: true });
        return box;
      };
      plot.replaceChildren(html("div", { class: "pair" }, side(a, "a"), side(b, "b")));
    }
    plot.dataset.drawn = itemKey(item);
    if (pressedAt !== null) {
      const start = pressedAt;
      pressedAt = null;
      requestAnimationFrame(() => performance.measure("spectator:label-to-drawn", { start, end: performance.now() }));
    }
    prefetch(i + 1);
  }

  function drawForm(item) {
    const previous = done.get(itemKey(item));
    const note = previous ? html("p", { class: "muted" }, "labelled already: submitting again stores nothing new") : "";
    if (state.kind === "return") {
      const input = html("input", { type: "number", step: "any", name: "return", required: true, "data-testid": "return",
        "aria-label": "return", placeholder: "return" });
      input.addEventListener("keydown", (e) => {
        if (e.key === "n" || e.key === "s") { e.preventDefault(); next(); }
        if (e.key === "Enter") pressedAt = e.timeStamp;
      });
      const f = html("form", { class: "choices", onsubmit: (e) => {
        e.preventDefault();
        if (pressedAt === null) pressedAt = e.timeStamp;
        submit(item, input.value === "" ? NaN : Number(input.value));
      } },
        html("label", {}, "return ", input), html("button", { type: "submit", class: "primary" }, "Store (Enter)"));
      form.replaceChildren(f, note);
      input.focus();
    } else if (state.kind === "rating") {
      form.replaceChildren(html("div", { class: "choices" }, task.scale.map((level, k) =>
        html("button", { type: "button", "data-rating": level, onclick: (e) => { pressedAt = e.timeStamp; submit(item, level); } },
          html("kbd", {}, String(k + 1)), ` ${level}`))), note);
    } else {
      const choice = (value, key, text) => html("button", { type: "button", "data-preferred": value,
        onclick: (e) => { pressedAt = e.timeStamp; submit(item, value); } }, html("kbd", {}, key), ` ${text}`);
      form.replaceChildren(html("div", { class: "choices" }, choice("a", "a", "A is better"), choice("b", "b", "B is better"),
        choice("tie", "t", "a tie")), note);
    }
  }

  async function submit(item, value) {
    let path;
    let body;
    if (state.kind === "return") {
      if (!Number.isFinite(value)) {
        log(html("div", { class: "error" }, "type a number, then Enter"));
        pressedAt = null;
        return;
      }
      path = "/v1/labels";
      body = { episode_id: item.episode_id, return: value, source };
    } else if (state.kind === "rating") {
      path = "/v1/ratings";
      body = { task: state.task, episode_id: item.episode_id, rating: value, source };
    } else {
      path = "/v1/preferences";
      body = { task: state.task, a: item.a, b: item.b, preferred: value, source,
        preference_id: preferenceId(state.task, item.a, item.b, source) };
    }
    const key = itemKey(item);
    try {
      const answer = await api(path, { method: "POST", body });
      done.set(key, answer);
      const li = queueList.querySelector(`li[data-key="${CSS.escape(key)}"]`);
      if (li) li.classList.add("done");
      log(html("div", { class: answer.duplicate ? "muted" : "ok", "data-stored": key },
        `${answer.duplicate ? "already stored" : "stored"} ${path}: ${JSON.stringify(answer)}`));
      next();
    } catch (error) {
      pressedAt = null;
      log(html("div", { class: "error", "data-problem": error.slug },
        `${error.status} ${error.slug || ""}: ${error.message}`));
    }
  }

  function next() {
    for (let k = current + 1; k < queue.length; k++) {
      if (!done.has(itemKey(queue[k]))) return show(k);
    }
    return show(queue.length);
  }

  const press = (value) => (e) => {
    const item = queue[current];
    if (!item || (state.kind === "return")) return;
    pressedAt = e.timeStamp;
    submit(item, value);
  };
  const bindings = {
    n: () => next(),
    s: () => next(),
    r: () => loadQueue().then(() => show(0)).catch((e) => plot.replaceChildren(errorBox(e))),
  };
  if (state.kind === "rating") {
    task.scale.forEach((level, k) => { if (k < 9) bindings[String(k + 1)] = press(level); });
  }
  if (state.kind === "preference") Object.assign(bindings, { a: press("a"), b: press("b"), t: press("tie") });
  keys(bindings);

  await loadQueue();
  await show(0);
}
