// Small SVG drawing helpers: elements, a line chart with a step cursor and an uncertainty
// band, a 2D map with zones and a path, and a heat map. Colours go in as presentation
// attributes (the page's Content-Security-Policy allows no inline styles).

const NS = "http://www.w3.org/2000/svg";

export const PALETTE = ["#2057b3", "#c2410c", "#1b7f3b", "#7c3aed", "#b3261e", "#0e7490",
  "#a16207", "#be185d", "#4b5563", "#15803d"];

export function svg(tag, attrs = {}, parent = null) {
  const node = document.createElementNS(NS, tag);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, String(v));
  if (parent) parent.appendChild(node);
  return node;
}

export function html(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === undefined || v === null || v === false) continue;
    if (k === "class") node.className = v;
    else if (k.startsWith("on")) node.addEventListener(k.slice(2), v);
    else if (v === true) node.setAttribute(k, "");
    else node.setAttribute(k, String(v));
  }
  for (const child of children.flat()) {
    if (child === null || child === undefined || child === false) continue;
    node.append(child instanceof Node ? child : String(child));
  }
  return node;
}

export function fmt(value, digits = 3) {
  if (value === null || value === undefined || Number.isNaN(value)) return "–";
  const a = Math.abs(value);
  if (a !== 0 && (a < 1e-3 || a >= 1e4)) return value.toExponential(2);
  return value.toFixed(digits);
}

function extent(values) {
  let lo = Infinity;
  let hi = -Infinity;
  for (const v of values) {
    if (Number.isFinite(v)) {
      if (v < lo) lo = v;
      if (v > hi) hi = v;
    }
  }
  if (lo === Infinity) return [0, 1];
  if (lo === hi) return [lo - 0.5, hi + 0.5];
  const pad = (hi - lo) * 0.05;
  return [lo - pad, hi + pad];
}

function polyline(xs, ys) {
  let d = "";
  for (let i = 0; i < xs.length; i++) {
    if (!Number.isFinite(ys[i])) continue;
    d += `${d ? "L" : "M"}${xs[i].toFixed(1)},${ys[i].toFixed(1)}`;
  }
  return d;
}

/**
 * A line chart of series over steps 0 … n−1, with a vertical cursor at a step.
 * series: [{label, values, color?, band?: [lo[], hi[]], dashed?}]
 * Returns {node, setCursor(t)}.
 */
export function lineChart({ series, title, width = 520, height = 150, n, cursor: withCursor = true }) {
  const margin = { l: 44, r: 8, t: 16, b: 18 };
  const root = svg("svg", { width, height, viewBox: `0 0 ${width} ${height}`, role: "img" });
  if (title) svg("text", { x: margin.l, y: 11 }, root).textContent = title;
  const steps = n ?? Math.max(1, ...series.map((s) => s.values.length));
  const all = [];
  for (const s of series) {
    all.push(...s.values);
    if (s.band) all.push(...s.band[0], ...s.band[1]);
  }
  const [lo, hi] = extent(all);
  const w = width - margin.l - margin.r;
  const h = height - margin.t - margin.b;
  const x = (i) => margin.l + (steps <= 1 ? 0 : (i / (steps - 1)) * w);
  const y = (v) => margin.t + h - ((v - lo) / (hi - lo)) * h;
  svg("line", { class: "axis", x1: margin.l, x2: margin.l + w, y1: margin.t + h, y2: margin.t + h }, root);
  svg("line", { class: "axis", x1: margin.l, x2: margin.l, y1: margin.t, y2: margin.t + h }, root);
  if (lo < 0 && hi > 0) {
    svg("line", { class: "axis", x1: margin.l, x2: margin.l + w, y1: y(0), y2: y(0) }, root);
  }
  svg("text", { x: 2, y: margin.t + 8 }, root).textContent = fmt(hi, 2);
  svg("text", { x: 2, y: margin.t + h }, root).textContent = fmt(lo, 2);
  svg("text", { x: margin.l + w - 30, y: height - 4 }, root).textContent = `step ${steps - 1}`;
  series.forEach((s, k) => {
    const color = s.color || PALETTE[k % PALETTE.length];
    const xs = s.values.map((_, i) => x(i));
    if (s.band) {
      const [low, high] = s.band;
      let d = "";
      for (let i = 0; i < high.length; i++) d += `${i ? "L" : "M"}${x(i).toFixed(1)},${y(high[i]).toFixed(1)}`;
      for (let i = low.length - 1; i >= 0; i--) d += `L${x(i).toFixed(1)},${y(low[i]).toFixed(1)}`;
      svg("path", { d: `${d}Z`, class: "band", fill: color }, root);
    }
    const attrs = { d: polyline(xs, s.values.map(y)), fill: "none", stroke: color, "stroke-width": 1.4 };
    if (s.dashed) attrs["stroke-dasharray"] = "4 3";
    svg("path", attrs, root);
  });
  const cursor = svg("line", { class: "cursor", y1: margin.t, y2: margin.t + h, x1: x(0), x2: x(0) }, root);
  if (!withCursor) cursor.remove();
  return {
    node: root,
    setCursor(t) {
      const cx = x(Math.max(0, Math.min(steps - 1, t)));
      cursor.setAttribute("x1", cx);
      cursor.setAttribute("x2", cx);
    },
  };
}

/** A legend for series: [{label, color}]. */
export function legend(series) {
  return html("div", { class: "legend" }, series.map((s, k) => {
    const swatch = html("span", { class: "swatch" });
    swatch.style.background = s.color || PALETTE[k % PALETTE.length];
    return html("span", {}, swatch, s.label);
  }));
}

/**
 * A 2D map of `layout` (extent, zones) with the path `points` ([[x, y], …]) and the agent at
 * a step. Moving's treasure is drawn where it is at that step. Returns {node, setCursor(t)}.
 */
export function mapChart({ layout, points, size = 300, title }) {
  const [x0, x1, y0, y1] = layout.extent;
  const pad = 6;
  const root = svg("svg", { width: size, height: size + (title ? 14 : 0), role: "img" });
  const top = title ? 14 : 0;
  if (title) svg("text", { x: pad, y: 11 }, root).textContent = title;
  const sx = (v) => pad + ((v - x0) / (x1 - x0)) * (size - 2 * pad);
  const sy = (v) => top + size - pad - ((v - y0) / (y1 - y0)) * (size - 2 * pad);
  svg("rect", { x: sx(x0), y: sy(y1), width: sx(x1) - sx(x0), height: sy(y0) - sy(y1), fill: "#fff", stroke: "#bbb" }, root);
  for (const zone of layout.zones) {
    const [a, b, c, d] = zone.rect;
    svg("rect", { class: `zone-${zone.kind}`, x: sx(a), y: sy(d), width: sx(c) - sx(a), height: sy(b) - sy(d) }, root)
      .appendChild(svg("title")).textContent = zone.name;
  }
  let moving = null;
  if (layout.treasure_left) {
    const [ty0, ty1] = layout.treasure_y;
    moving = svg("rect", { class: "zone-treasure", y: sy(ty1), height: sy(ty0) - sy(ty1),
      width: sx(layout.treasure_width) - sx(0) }, root);
  }
  const path = points.map((p) => [sx(p[0]), sy(p[1])]);
  svg("path", { class: "path", d: polyline(path.map((p) => p[0]), path.map((p) => p[1])) }, root);
  if (path.length) svg("circle", { class: "start", cx: path[0][0], cy: path[0][1], r: 3.5 }, root);
  const agent = svg("circle", { class: "agent", r: 5, cx: path.length ? path[0][0] : 0, cy: path.length ? path[0][1] : 0 }, root);
  const view = {
    node: root,
    setCursor(t) {
      if (!path.length) return;
      const i = Math.max(0, Math.min(path.length - 1, t));
      agent.setAttribute("cx", path[i][0]);
      agent.setAttribute("cy", path[i][1]);
      if (moving) {
        const lefts = layout.treasure_left;
        moving.setAttribute("x", sx(lefts[Math.min(i, lefts.length - 1)]));
      }
    },
  };
  view.setCursor(0);
  return view;
}

/** A diverging colour for v in [−1, 1]: blue (negative), white, red (positive). */
export function diverging(v) {
  const t = Math.max(-1, Math.min(1, v));
  const mix = (a, b, f) => Math.round(a + (b - a) * f);
  const [r, g, b] = t < 0
    ? [mix(255, 33, -t), mix(255, 102, -t), mix(255, 172, -t)]
    : [mix(255, 178, t), mix(255, 24, t), mix(255, 43, t)];
  return `rgb(${r},${g},${b})`;
}

/** A sequential colour for v in [0, 1] (white to dark purple), for spreads. */
export function sequential(v) {
  const t = Math.max(0, Math.min(1, v));
  const mix = (a, b) => Math.round(a + (b - a) * t);
  return `rgb(${mix(255, 63)},${mix(255, 0)},${mix(255, 125)})`;
}

/** A heat map of grid[y][x] (lowest y first) over `extent`, coloured by colour(v). */
export function heatMap({ grid, extent: ext, colour, size = 220, title, zones = [] }) {
  const rows = grid.length;
  const cols = grid[0].length;
  const top = title ? 14 : 0;
  const root = svg("svg", { width: size, height: size + top, role: "img" });
  if (title) svg("text", { x: 0, y: 11 }, root).textContent = title;
  const cw = size / cols;
  const ch = size / rows;
  for (let j = 0; j < rows; j++) {
    for (let i = 0; i < cols; i++) {
      svg("rect", { x: (i * cw).toFixed(2), y: (top + size - (j + 1) * ch).toFixed(2),
        width: (cw + 0.4).toFixed(2), height: (ch + 0.4).toFixed(2), fill: colour(grid[j][i]) }, root);
    }
  }
  const [x0, x1, y0, y1] = ext;
  const sx = (v) => ((v - x0) / (x1 - x0)) * size;
  const sy = (v) => top + size - ((v - y0) / (y1 - y0)) * size;
  for (const zone of zones) {
    const [a, b, c, d] = zone.rect;
    svg("rect", { x: sx(a), y: sy(d), width: sx(c) - sx(a), height: sy(b) - sy(d), fill: "none",
      stroke: "#222", "stroke-dasharray": "3 2" }, root).appendChild(svg("title")).textContent = zone.name;
  }
  return root;
}

/** A scatter path of 2-d points coloured by step (early light, late dark). */
export function phasePlot({ tracks, size = 200, title }) {
  const top = title ? 14 : 0;
  const root = svg("svg", { width: size, height: size + top, role: "img" });
  if (title) svg("text", { x: 0, y: 11 }, root).textContent = title;
  const xs = tracks.flatMap((t) => t.points.map((p) => p[0]));
  const ys = tracks.flatMap((t) => t.points.map((p) => p[1]));
  const [xl, xh] = extent(xs);
  const [yl, yh] = extent(ys);
  const pad = 8;
  const sx = (v) => pad + ((v - xl) / (xh - xl)) * (size - 2 * pad);
  const sy = (v) => top + size - pad - ((v - yl) / (yh - yl)) * (size - 2 * pad);
  svg("rect", { x: 0.5, y: top + 0.5, width: size - 1, height: size - 1, fill: "#fff", stroke: "#ddd" }, root);
  tracks.forEach((track, k) => {
    const color = track.color || PALETTE[k % PALETTE.length];
    const pts = track.points;
    svg("path", { d: polyline(pts.map((p) => sx(p[0])), pts.map((p) => sy(p[1]))), fill: "none",
      stroke: color, "stroke-opacity": 0.5, "stroke-width": 1 }, root);
    pts.forEach((p, i) => {
      svg("circle", { cx: sx(p[0]), cy: sy(p[1]), r: 2, fill: color,
        "fill-opacity": (0.25 + 0.75 * (i / Math.max(1, pts.length - 1))).toFixed(2) }, root);
    });
  });
  svg("text", { x: pad, y: top + size - 2 }, root).textContent = `h₁ ${fmt(xl, 2)} … ${fmt(xh, 2)}`;
  svg("text", { x: size - 2, y: top + 10, "text-anchor": "end" }, root).textContent = `h₂ ${fmt(yl, 2)} … ${fmt(yh, 2)}`;
  return root;
}

/** A paragraph saying what failed: the API's problem (path, status, type, detail) or the error. */
export function errorBox(error) {
  const text = error && error.status
    ? `${error.path}: ${error.status} ${error.slug || ""}: ${error.message}`
    : String(error);
  return html("p", { class: "error", role: "alert" }, text);
}

/** Round values from lo to hi, about `count` of them (steps of 1, 2 or 5 × 10^k). */
export function niceTicks(lo, hi, count = 5) {
  if (!(hi > lo)) return [lo];
  const raw = (hi - lo) / count;
  const p = 10 ** Math.floor(Math.log10(raw));
  const step = [1, 2, 5, 10].map((m) => m * p).find((s) => s >= raw) || 10 * p;
  const ticks = [];
  for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) ticks.push(+v.toPrecision(12));
  return ticks;
}

/** A step count as a short label: 950, 12.5k, 1.2M. */
export function fmtSteps(value) {
  const a = Math.abs(value);
  if (a >= 1e6) return `${+(value / 1e6).toFixed(2)}M`;
  if (a >= 1e3) return `${+(value / 1e3).toFixed(1)}k`;
  return String(Math.round(value));
}

/**
 * A chart of series over a numeric x (environment steps), with vertical markers (a version
 * published at a step) and horizontal lines (a budget).
 * series: [{label, xs, ys (null: no point), color?, dashed?, step?, width?, opacity?, axis?: "right", key?}]
 * markers: [{x, label}]; hlines: [{y, label}]; xDomain: [x0, x1] (default: the data's);
 * yFrom: the left axis's lowest value (0 for counts). Series on the right axis get their own
 * scale, drawn on the right. Returns the <svg>.
 */
export function xyChart({ series, title, width = 560, height = 240, xDomain, yFrom, markers = [], hlines = [], xLabel = "environment steps" }) {
  const right = series.some((s) => s.axis === "right");
  const margin = { l: 48, r: right ? 48 : 12, t: 18, b: 30 };
  const root = svg("svg", { width, height, viewBox: `0 0 ${width} ${height}`, role: "img" });
  if (title) svg("text", { x: margin.l, y: 12 }, root).textContent = title;
  const w = width - margin.l - margin.r;
  const h = height - margin.t - margin.b;
  const finite = (v) => v !== null && v !== undefined && Number.isFinite(v);
  const xsAll = series.flatMap((s) => s.xs).concat(markers.map((m) => m.x));
  const [dx0, dx1] = xDomain || [Math.min(0, ...xsAll), Math.max(1, ...xsAll)];
  const x = (v) => margin.l + (dx1 > dx0 ? ((v - dx0) / (dx1 - dx0)) * w : 0);
  const scale = (side) => {
    const values = series.filter((s) => (s.axis === "right") === (side === "right")).flatMap((s) => s.ys.filter(finite));
    if (side === "left") values.push(...hlines.map((l) => l.y));
    let [lo, hi] = extent(values);
    if (side === "left" && yFrom !== undefined) {
      lo = yFrom;
      hi = Math.max(hi, yFrom + 1);
    }
    return { lo, hi, y: (v) => margin.t + h - ((v - lo) / (hi - lo)) * h };
  };
  const left = scale("left");
  const rightScale = right ? scale("right") : null;
  svg("line", { class: "axis", x1: margin.l, x2: margin.l + w, y1: margin.t + h, y2: margin.t + h }, root);
  svg("line", { class: "axis", x1: margin.l, x2: margin.l, y1: margin.t, y2: margin.t + h }, root);
  if (left.lo < 0 && left.hi > 0) svg("line", { class: "axis", x1: margin.l, x2: margin.l + w, y1: left.y(0), y2: left.y(0) }, root);
  const tick = (v) => (Number.isInteger(v) ? String(v) : fmt(v, 2));
  svg("text", { x: margin.l - 4, y: margin.t + 8, "text-anchor": "end" }, root).textContent = tick(left.hi);
  svg("text", { x: margin.l - 4, y: margin.t + h, "text-anchor": "end" }, root).textContent = tick(left.lo);
  if (rightScale) {
    svg("line", { class: "axis", x1: margin.l + w, x2: margin.l + w, y1: margin.t, y2: margin.t + h }, root);
    svg("text", { x: margin.l + w + 4, y: margin.t + 8 }, root).textContent = tick(rightScale.hi);
    svg("text", { x: margin.l + w + 4, y: margin.t + h }, root).textContent = tick(rightScale.lo);
  }
  for (const v of niceTicks(dx0, dx1, 5)) {
    svg("line", { class: "axis", x1: x(v), x2: x(v), y1: margin.t + h, y2: margin.t + h + 3 }, root);
    svg("text", { x: x(v), y: margin.t + h + 13, "text-anchor": v === dx0 ? "start" : "middle" }, root).textContent = fmtSteps(v);
  }
  svg("text", { x: margin.l + w / 2, y: height - 3, "text-anchor": "middle" }, root).textContent = xLabel;
  for (const line of hlines) {
    svg("line", { class: "hline", x1: margin.l, x2: margin.l + w, y1: left.y(line.y), y2: left.y(line.y) }, root);
    svg("text", { x: margin.l + 4, y: left.y(line.y) - 3 }, root).textContent = line.label;
  }
  for (const m of markers) {
    const g = svg("g", { class: "version-marker", "data-label": m.label }, root);
    svg("line", { x1: x(m.x), x2: x(m.x), y1: margin.t, y2: margin.t + h }, g);
    const atEnd = x(m.x) > margin.l + w - 24; // its label inside the chart
    svg("text", { x: x(m.x) + (atEnd ? -2 : 2), y: margin.t + 8, "text-anchor": atEnd ? "end" : "start" }, g).textContent = m.label;
  }
  series.forEach((s, k) => {
    const y = s.axis === "right" ? rightScale.y : left.y;
    const color = s.color || PALETTE[k % PALETTE.length];
    let d = "";
    let last = null;
    for (let i = 0; i < s.xs.length; i++) {
      if (!finite(s.ys[i])) { last = null; continue; }
      const px = x(s.xs[i]).toFixed(1);
      const py = y(s.ys[i]).toFixed(1);
      if (last === null) d += `M${px},${py}`;
      else if (s.step) d += `H${px}V${py}`;
      else d += `L${px},${py}`;
      last = py;
    }
    const attrs = { d, fill: "none", stroke: color, "stroke-width": s.width || 1.4, class: "series" };
    if (s.key) attrs["data-series"] = s.key;
    if (s.opacity !== undefined) attrs["stroke-opacity"] = s.opacity;
    if (s.dashed) attrs["stroke-dasharray"] = "4 3";
    svg("path", attrs, root);
  });
  return root;
}
