// The page's place is the URL's fragment, #/<view>?<params> (never a token: that stays in
// sessionStorage). setParams records a view's state without drawing it again.

export function parseHash(hash = location.hash) {
  const text = hash.replace(/^#\/?/, "");
  const [view, query = ""] = text.split("?");
  return { view: view || "models", params: Object.fromEntries(new URLSearchParams(query)) };
}

export function hashOf(view, params = {}) {
  const query = new URLSearchParams();
  for (const [k, v] of Object.entries(params)) if (v !== undefined && v !== null && v !== "") query.set(k, String(v));
  const text = query.toString();
  return `#/${view}${text ? `?${text}` : ""}`;
}

// stage: the element the view draws into; a stage no longer on the page (a newer drawing
// replaced it) records nothing.
export function setParams(view, params, stage) {
  if (stage && !stage.isConnected) return;
  const next = hashOf(view, params);
  if (next !== location.hash) history.replaceState(null, "", next);
}
