// The API as the page calls it: JSON in and out, the bearer token from sessionStorage.
//
// The token never goes into a URL (it would land in the history, in logs and in a Referer):
// it is kept for this tab only and sent as the Authorization header. An answer of 401
// anywhere means the token is wrong or gone: the app shows its login again.

const TOKEN_KEY = "spectator-token";

export class ApiError extends Error {
  constructor(status, problem, path) {
    const detail = problem && problem.detail ? problem.detail : `HTTP ${status}`;
    super(detail);
    this.status = status;
    this.problem = problem || {};
    this.path = path;
    this.slug = (this.problem.type || "").replace("urn:spectator:problem:", "");
  }
}

export function token() {
  return sessionStorage.getItem(TOKEN_KEY);
}

export function setToken(value) {
  if (value) sessionStorage.setItem(TOKEN_KEY, value);
  else sessionStorage.removeItem(TOKEN_KEY);
}

let onUnauthorized = () => {};

export function whenUnauthorized(handler) {
  onUnauthorized = handler;
}

/** `path` with `params` as its query string (undefined and null ones left out). */
export function withQuery(path, params) {
  const query = new URLSearchParams();
  for (const [k, v] of Object.entries(params || {})) {
    if (v !== undefined && v !== null && v !== "") query.set(k, String(v));
  }
  const text = query.toString();
  return text ? `${path}?${text}` : path;
}

/** The JSON answer of `method path` (with `body` as JSON); throws an ApiError otherwise. */
export async function api(path, { method = "GET", body, signal } = {}) {
  const headers = { Accept: "application/json" };
  const t = token();
  if (t) headers.Authorization = `Bearer ${t}`;
  if (body !== undefined) headers["Content-Type"] = "application/json";
  const res = await fetch(path, {
    method,
    headers,
    body: body === undefined ? undefined : JSON.stringify(body),
    signal,
    cache: "no-store",
  });
  const text = await res.text();
  let data = null;
  if (text) {
    try {
      data = JSON.parse(text);
    } catch {
      data = { detail: text.slice(0, 200) };
    }
  }
  if (!res.ok) {
    const error = new ApiError(res.status, data, path);
    if (res.status === 401) onUnauthorized(error);
    throw error;
  }
  return data;
}
