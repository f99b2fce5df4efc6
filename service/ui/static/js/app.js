// The page: login (when the server has tokens), the five views and the keyboard.
//
// GET /ui/session answers 200 when no token is needed or the one kept in sessionStorage is
// accepted, 401 otherwise: then only the login is shown and no data is asked for.

import { ApiError, api, setToken, token, whenUnauthorized } from "./api.js";
import { showEpisodes } from "./episodes.js";
import { showLabel } from "./label.js";
import { showLoops } from "./loops.js";
import { showModels } from "./models.js";
import { showProbe } from "./probe.js";
import { parseHash } from "./route.js";
import { html } from "./svg.js";

const VIEWS = { models: showModels, episodes: showEpisodes, label: showLabel, probe: showProbe, loops: showLoops };
const GLOBAL_KEYS = { m: "models", e: "episodes", l: "label", p: "probe", o: "loops" };

const main = document.getElementById("main");
const nav = document.getElementById("nav");
const login = document.getElementById("login");
const help = document.getElementById("help");
const who = document.getElementById("who");
const logout = document.getElementById("logout");
let viewKeys = {};
let session = null;
let drawing = 0;

function showLogin(message = "") {
  session = null;
  nav.hidden = true;
  logout.hidden = true;
  main.replaceChildren();
  who.textContent = "";
  login.hidden = false;
  document.getElementById("login-error").textContent = message;
  document.getElementById("token").focus();
}

async function start() {
  try {
    session = await api("/ui/session");
  } catch (error) {
    if (error instanceof ApiError && error.status === 401) {
      showLogin(token() ? "That token was not accepted." : "");
      return;
    }
    throw error;
  }
  login.hidden = true;
  nav.hidden = false;
  logout.hidden = !session.tokens;
  who.textContent = `spectator ${session.version}${session.tokens ? " · logged in" : ""}`;
  await route();
}

async function route() {
  if (!session) return;
  let { view, params } = parseHash();
  if (view.startsWith("loops/")) { // #/loops/NAME, as #/loops?loop=NAME
    params = { ...params, loop: decodeURIComponent(view.slice("loops/".length)) };
    view = "loops";
  }
  const show = VIEWS[view] || showModels;
  for (const a of nav.querySelectorAll("a")) a.classList.toggle("active", a.dataset.view === (VIEWS[view] ? view : "models"));
  viewKeys = {};
  const mine = ++drawing;
  main.dataset.view = view;
  // Each drawing gets a stage of its own: once a newer one has replaced it, it is detached,
  // so a view still finishing an older drawing draws (and records its URL) nowhere.
  const stage = html("div", { class: "stage" }, html("p", { class: "muted" }, "loading …"));
  main.replaceChildren(stage);
  try {
    await show(stage, params, (bindings) => { if (mine === drawing) viewKeys = bindings; });
  } catch (error) {
    if (error instanceof ApiError && error.status === 401) return;
    if (mine !== drawing) return;
    stage.replaceChildren(html("p", { class: "error", role: "alert" },
      error instanceof ApiError ? `${error.path}: ${error.status} ${error.slug}: ${error.message}` : String(error)));
    console.warn(error);
  }
}

whenUnauthorized(() => showLogin("The server refused the token: log in again."));

document.getElementById("login-form").addEventListener("submit", async (event) => {
  event.preventDefault();
  const field = document.getElementById("token");
  setToken(field.value.trim());
  field.value = "";
  await start();
});

logout.addEventListener("click", () => {
  setToken(null);
  showLogin();
});

document.getElementById("help-button").addEventListener("click", () => help.showModal());

window.addEventListener("hashchange", () => route());

document.addEventListener("keydown", (event) => {
  if (event.ctrlKey || event.metaKey || event.altKey) return;
  const target = event.target;
  if (target instanceof HTMLInputElement || target instanceof HTMLSelectElement || target instanceof HTMLTextAreaElement) return;
  if (event.key === "?") {
    event.preventDefault();
    if (help.open) help.close();
    else help.showModal();
    return;
  }
  if (!session || help.open) return;
  const handler = viewKeys[event.key];
  if (handler) {
    event.preventDefault();
    handler(event);
    return;
  }
  const view = GLOBAL_KEYS[event.key];
  if (view) {
    event.preventDefault();
    location.hash = `#/${view}`;
  }
});

start();
