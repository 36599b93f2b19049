// cosim board: builds the pages from window.BOARD (data.js) and window.BOARD_REPLAY (replays/*.js); no libraries.
"use strict";
const B = window.BOARD;
const COLOURS = { laneFill: "#cfe0f5", laneLine: "#3b6fb6", ego: "#f2c12e", agent: "#8c8c8c", plan: "#d9480f",
                  proposal: "#f4a261" };
const params = new URLSearchParams(window.location.search);
const runOf = Object.fromEntries(B.runs.map((r) => [r.key, r]));
const depth = document.getElementById("scenario") ? "../" : "";

function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") node.className = v; else if (k.startsWith("on")) node.addEventListener(k.slice(2), v);
    else node.setAttribute(k, v);
  }
  for (const c of children.flat()) node.append(c instanceof Node ? c : document.createTextNode(c ?? ""));
  return node;
}

// A sortable, filterable table. columns: [{label, value(row), num, cell(row) -> node|text, cls(row)}]
function table(columns, rows, opts = {}) {
  const wrap = el("div");
  const filter = el("input", { class: "filter", type: "search", placeholder: "filter rows..." });
  const tbody = el("tbody");
  let sortCol = opts.sort ?? -1, asc = opts.asc ?? true;
  const heads = columns.map((c, i) => el("th", { class: c.num ? "" : "text", onclick: () => {
    asc = sortCol === i ? !asc : true; sortCol = i; draw(); } }, c.label));
  function draw() {
    heads.forEach((h, i) => { h.classList.toggle("sorted-asc", i === sortCol && asc);
                              h.classList.toggle("sorted-desc", i === sortCol && !asc); });
    const needle = filter.value.toLowerCase();
    let shown = rows.filter((r) => !needle || columns.some((c) => String(c.value(r) ?? "").toLowerCase()
      .includes(needle)));
    if (sortCol >= 0) {
      const c = columns[sortCol];
      shown = shown.slice().sort((a, b) => {
        const x = c.value(a), y = c.value(b);
        const d = c.num ? (x ?? -Infinity) - (y ?? -Infinity) : String(x).localeCompare(String(y));
        return asc ? d : -d;
      });
    }
    tbody.replaceChildren(...shown.map((r) => el("tr", {}, columns.map((c) => el("td", {
      class: (c.num ? "" : "text ") + (c.cls ? c.cls(r) : "") }, c.cell ? c.cell(r) : fmt(c.value(r)))))));
  }
  filter.addEventListener("input", draw);
  draw();
  if (opts.filter !== false) wrap.append(filter);
  wrap.append(el("table", { class: "board" }, el("thead", {}, el("tr", {}, heads)), tbody));
  return wrap;
}

function fmt(v) { return v === null || v === undefined ? "" : typeof v === "number" ? String(+v.toFixed(2)) : v; }
const short = (m) => m.replace("ego_", "").replace(/_/g, " ");
const metricColumns = B.metrics.map((m) => ({ label: short(m), num: true, value: (r) => r.metrics ? r.metrics[m]
                                              : r[m] }));

function runsTable() {
  const cols = [{ label: "run", value: (r) => r.name }, { label: "planner", value: (r) => r.planner },
    { label: "agents", value: (r) => r.agents + ":" + r.params + (r.overrides ? " " + r.overrides : "") },
    { label: "score is", value: (r) => r.kind }, { label: "n", num: true, value: (r) => r.n },
    { label: "score", num: true, value: (r) => r.score }, ...metricColumns,
    { label: "incomplete", value: (r) => r.problems.join("; "), cls: () => "problem" }];
  return table(cols, B.runs, { sort: 5, asc: false });
}

function pivot(field) {
  const names = [...new Set(B.runs.flatMap((r) => Object.keys(r[field])))].sort();
  const cols = [{ label: "run", value: (r) => r.name }, { label: "score is", value: (r) => r.kind },
    ...names.map((n) => ({ label: n, num: true, value: (r) => r[field][n] }))];
  return table(cols, B.runs);
}

function resultsTable(rows, withRun = true) {
  const cols = [
    ...(withRun ? [{ label: "run", value: (r) => runOf[r.run].name }] : []),
    { label: "scenario", value: (r) => r.id, cell: (r) => el("a", { href: depth + r.page }, r.id) },
    { label: "city", value: (r) => r.city }, { label: "type", value: (r) => r.type },
    { label: "score is", value: (r) => runOf[r.run].kind }, { label: "score", num: true, value: (r) => r.score },
    ...metricColumns, { label: "validity flags", value: (r) => r.flags, cls: (r) => r.flags ? "bad" : "" }];
  return table(cols, rows);
}

function compareForm() {
  const pick = (name, fallback) => el("select", { name }, B.runs.map((r) => {
    const o = el("option", { value: r.key }, `${r.name} (${r.kind})`);
    if ((params.get(name) ?? fallback) === r.key) o.selected = true;
    return o;
  }));
  const a = pick("a", B.runs[0]?.key), b = pick("b", B.runs[1]?.key ?? B.runs[0]?.key);
  return el("form", { action: depth + "compare.html", method: "get" }, "A ", a, " B ", b, " ",
            el("button", { type: "submit" }, "compare"));
}

function comparePage(root) {
  const a = runOf[params.get("a")] ?? B.runs[0], b = runOf[params.get("b")] ?? B.runs[1] ?? B.runs[0];
  const mine = (run) => Object.fromEntries(B.results.filter((r) => r.run === run.key).map((r) => [r.id, r]));
  const ra = mine(a), rb = mine(b);
  const shared = Object.keys(ra).filter((id) => id in rb).sort();
  const rows = shared.map((id) => ({ id, a: ra[id], b: rb[id], d: rb[id].score - ra[id].score }));
  const mean = (xs) => xs.length ? xs.reduce((s, x) => s + x, 0) / xs.length : NaN;
  const better = rows.filter((r) => r.d > 0).length, worse = rows.filter((r) => r.d < 0).length;
  root.append(el("p", {}, `A: ${a.name} (${a.kind}) · B: ${b.name} (${b.kind}) · ${shared.length} shared ` +
    `scenarios · mean A ${fmt(mean(rows.map((r) => r.a.score)))}, mean B ${fmt(mean(rows.map((r) => r.b.score)))}, ` +
    `mean B − A ${fmt(mean(rows.map((r) => r.d)))} · B better on ${better}, worse on ${worse}`));
  if (a.kind !== b.kind) root.append(el("p", { class: "problem" }, `A is scored as ${a.kind} and B as ${b.kind}.`));
  const page = (r) => `${r.a.page}?a=${a.key}&b=${b.key}`;
  root.append(table([
    { label: "scenario", value: (r) => r.id, cell: (r) => el("a", { href: page(r) }, r.id) },
    { label: "city", value: (r) => r.a.city }, { label: "type", value: (r) => r.a.type },
    { label: "A score", num: true, value: (r) => r.a.score }, { label: "B score", num: true, value: (r) => r.b.score },
    { label: "B − A", num: true, value: (r) => r.d, cls: (r) => r.d > 0 ? "better" : r.d < 0 ? "worse" : "" },
    { label: "A flags", value: (r) => r.a.flags, cls: (r) => r.a.flags ? "bad" : "" },
    { label: "B flags", value: (r) => r.b.flags, cls: (r) => r.b.flags ? "bad" : "" }], rows, { sort: 5 }));
}

// The square holding every given ego drive with 30 m around it (a fixed view shared by side-by-side replays).
function fixedView(replays) {
  const xs = replays.flatMap((r) => r.ego.map((e) => e[0])), ys = replays.flatMap((r) => r.ego.map((e) => e[1]));
  return { cx: (Math.min(...xs) + Math.max(...xs)) / 2, cy: (Math.min(...ys) + Math.max(...ys)) / 2,
           half: Math.max(Math.max(...xs) - Math.min(...xs), Math.max(...ys) - Math.min(...ys)) / 2 + 30 };
}

// A replay of one run on one scenario, drawn on a canvas with a time slider; onStep(k) hears every move of it.
function player(run, replay, fixed, onStep = () => {}, size = 460) {
  const canvas = el("canvas", { width: size, height: size });
  const ctx = canvas.getContext("2d");
  const steps = replay.ego.length;
  const slider = el("input", { type: "range", min: 0, max: steps - 1, value: 0 });
  const follow = el("input", { type: "checkbox" }), plans = el("input", { type: "checkbox", checked: "" });
  const clock = el("span", {});
  let timer = null;
  const play = el("button", { type: "button", onclick: () => {
    if (timer) { clearInterval(timer); timer = null; play.textContent = "play"; return; }
    play.textContent = "pause";
    timer = setInterval(() => { slider.value = (+slider.value + 1) % steps; draw(); onStep(+slider.value); },
                        1000 * replay.dt);
  } }, "play");
  function box(x, y, yaw, l, w, fill, edge) {
    ctx.save(); ctx.translate(x, y); ctx.rotate(yaw);
    ctx.fillStyle = fill; ctx.strokeStyle = edge; ctx.lineWidth = 0.15;
    ctx.fillRect(-l / 2, -w / 2, l, w); ctx.strokeRect(-l / 2, -w / 2, l, w); ctx.restore();
  }
  function line(points, colour, width) {
    if (!points || points.length < 2) return;
    ctx.beginPath(); ctx.strokeStyle = colour; ctx.lineWidth = width;
    points.forEach((p, i) => (i ? ctx.lineTo(p[0], p[1]) : ctx.moveTo(p[0], p[1]))); ctx.stroke();
  }
  function draw() {
    const k = Math.min(+slider.value, steps - 1), ego = replay.ego[k];
    const view = follow.checked ? { cx: ego[0], cy: ego[1], half: 60 } : fixed;
    const scale = size / (2 * view.half);
    ctx.setTransform(1, 0, 0, 1, 0, 0); ctx.clearRect(0, 0, size, size);
    ctx.setTransform(scale, 0, 0, -scale, size / 2 - scale * view.cx, size / 2 + scale * view.cy);
    ctx.lineCap = "round"; ctx.lineJoin = "round";
    for (const lane of replay.lanes) line(lane.xy, COLOURS.laneFill, lane.w);
    for (const lane of replay.lanes) line(lane.xy, COLOURS.laneLine, 1.2 / scale);
    for (const a of replay.agents) {
      const s = a.states[k - a.first];
      if (s && s[0] !== null) box(s[0], s[1], s[2], a.size[0], a.size[1], COLOURS.agent, "#444");
    }
    box(ego[0], ego[1], ego[2], replay.ego_size[0], replay.ego_size[1], COLOURS.ego, "#7a5c00");
    if (plans.checked && k > 0) {
      for (const p of (replay.proposals || [])[k - 1] || []) line(p, COLOURS.proposal, 1 / scale);
      line((replay.plans || [])[k - 1], COLOURS.plan, 2 / scale);
    }
    ctx.setTransform(1, 0, 0, 1, 0, 0);  // the scale bar: a round length near a fifth of the view
    const bar = [5, 10, 20, 50, 100, 200, 500, 1000].find((m) => m >= 2 * view.half / 8) ?? 1000;
    ctx.fillStyle = "#fff"; ctx.fillRect(size - 20 - bar * scale - 8, size - 34, bar * scale + 16, 26);
    ctx.fillStyle = "#000"; ctx.fillRect(size - 20 - bar * scale, size - 14, bar * scale, 3);
    ctx.font = "11px sans-serif"; ctx.textAlign = "center";
    ctx.fillText(`${bar} m`, size - 20 - bar * scale / 2, size - 18);
    clock.textContent = ` t = ${(k * replay.dt).toFixed(1)} s, ego ${ego[3].toFixed(1)} m/s `;
  }
  [follow, plans].forEach((c) => c.addEventListener("input", draw));
  slider.addEventListener("input", () => { draw(); onStep(+slider.value); });
  draw();
  const swatch = (colour, label) => el("span", {}, el("i", { style: `background:${colour}` }), label);
  const node = el("div", { class: "player" }, el("h3", {}, `${run.name} (${run.kind})`), canvas,
    el("div", { class: "controls" }, play, " ", slider, clock),
    el("div", { class: "controls" }, el("label", {}, follow, " follow the ego"), " ",
       el("label", {}, plans, " plan and proposals")),
    el("div", { class: "legend" }, swatch(COLOURS.ego, "ego"), swatch(COLOURS.agent, "agents"),
       swatch(COLOURS.laneFill, "lanes"), swatch(COLOURS.plan, "plan"), swatch(COLOURS.proposal, "proposals")));
  node.seek = (k) => { slider.value = k; draw(); };
  return node;
}

function scenarioPage(root) {
  const id = root.dataset.id;
  const rows = B.results.filter((r) => r.id === id);
  const first = rows[0];
  root.append(el("p", {}, `city ${first.city} · type ${first.type} · ${rows.length} runs`));
  root.append(el("h2", {}, "Metrics and validity"), table([
    { label: "run", value: (r) => runOf[r.run].name }, { label: "score is", value: (r) => runOf[r.run].kind },
    { label: "score", num: true, value: (r) => r.score }, ...metricColumns,
    { label: "validity flags", value: (r) => r.flags, cls: (r) => r.flags ? "bad" : "" },
    { label: "planner ms", num: true, value: (r) => r.planner_ms },
    { label: "warnings", value: (r) => r.warnings.join("; ") }], rows, { filter: false }));
  const replays = window.BOARD_REPLAY || {};
  const withReplay = rows.filter((r) => r.replay && replays[`${r.run}/${id}`]);
  root.append(el("h2", {}, "Replay"));
  if (!withReplay.length) {
    root.append(el("p", { class: "note" }, "No replay: these results come from a sweep database, which keeps no " +
                   "history (run cosim run to get one)."));
  } else {
    const players = el("div", { class: "players" });
    const picked = [params.get("a"), params.get("b")].filter((k) => withReplay.some((r) => r.run === k));
    if (picked.length === 2) {  // one view and one clock for both: moving either replay moves the other
      const pair = picked.map((k) => replays[`${k}/${id}`]), view = fixedView(pair), made = [];
      picked.forEach((k, i) => made.push(player(runOf[k], pair[i], view, (step) => made[1 - i].seek(step))));
      players.append(...made);
      root.append(el("p", { class: "note" }, "Both replays share one view and one clock."), players);
    } else {
      const select = el("select", {}, withReplay.map((r) => el("option", { value: r.run }, runOf[r.run].name)));
      const show = () => {
        const replay = replays[`${select.value}/${id}`];
        players.replaceChildren(player(runOf[select.value], replay, fixedView([replay])));
      };
      select.addEventListener("change", show);
      root.append(el("p", {}, "run ", select), players);
      show();
    }
  }
  const gifs = rows.filter((r) => r.gif);
  if (gifs.length) {
    root.append(el("h2", {}, "Renders (cosim render)"));
    gifs.forEach((r) => root.append(el("figure", {}, el("img", { src: depth + r.gif, alt: r.id }),
                                       el("figcaption", {}, runOf[r.run].name))));
  }
}

function main() {
  const at = (id) => document.getElementById(id);
  if (at("runs")) {
    at("runs").append(runsTable());
    at("cities").append(pivot("cities"));
    at("types").append(pivot("types"));
    at("results").append(resultsTable(B.results));
  }
  if (at("compare-form")) at("compare-form").append(compareForm());
  if (at("compare")) comparePage(at("compare"));
  if (at("scenario")) scenarioPage(at("scenario"));
}
main();
