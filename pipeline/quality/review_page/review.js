/* palum-batch review page: the table, the player and the marks (written by pipeline/quality/review.py).

   The page's data is the JSON of <script id="review-data">: columns [{key, label, kind, description}]
   and rows [row_id, asset, value per column] (asset: n of clips/<n>.js, -1 for a row with no motion;
   a number column's NaN is null). A row's motion is loaded when the row is opened, by a <script>
   tag (Chromium refuses to fetch file:// URLs); the file calls palumReviewClip(n, clip). Works offline, no
   libraries. */
(function () {
  "use strict";

  const DATA = JSON.parse(document.getElementById("review-data").textContent);
  const COLS = DATA.columns;
  const ROWS = DATA.rows;
  const PAGE = DATA.page_rows || 100;
  const COLOURS = DATA.group_colours.map((c) => "rgb(" + c.join(",") + ")");
  const VALUE = {};  // column key -> index into a row
  COLS.forEach((c, i) => { VALUE[c.key] = i + 2; });
  const STORE_KEY = "palum-review:" + DATA.page_key;
  const collator = new Intl.Collator(undefined, { numeric: true, sensitivity: "base" });
  const $ = (id) => document.getElementById(id);

  const state = {
    sortKey: null, sortDir: 1, page: 0, order: [], current: -1,
    filters: { verdict: "", target: "", source_character: "", mark: "", clip: "" },
  };
  let storageNote = "";
  const marks = loadMarks();

  // ------------------------------------------------------------------ marks
  function loadMarks() {
    try {
      const text = window.localStorage.getItem(STORE_KEY);
      const parsed = text ? JSON.parse(text) : {};
      return parsed && typeof parsed === "object" ? parsed : {};
    } catch (e) {
      storageNote = "marks are not saved: this browser blocks localStorage here";
      return {};
    }
  }
  function saveMarks() {
    try { window.localStorage.setItem(STORE_KEY, JSON.stringify(marks)); } catch (e) { /* shown in the note */ }
  }
  function setMark(i, mark) {
    const id = ROWS[i][0];
    if (!mark || marks[id] === mark) delete marks[id]; else marks[id] = mark;
    saveMarks();
    const tr = document.querySelector('tbody tr[data-i="' + i + '"]');
    if (tr) tr.lastElementChild.innerHTML = markButtons(i);
    if (i === state.current) updatePlayerMarks();
    updateCount();
  }
  function markOf(i) { return marks[ROWS[i][0]] || ""; }
  function field(i, key) { return key in VALUE ? ROWS[i][VALUE[key]] : ""; }
  function markedRows() {
    const out = [];
    for (let i = 0; i < ROWS.length; i++) {
      const mark = markOf(i);
      if (mark) out.push({ row_id: ROWS[i][0], source_character: field(i, "source_character"), clip: field(i, "clip"),
        target: field(i, "target"), verdict: field(i, "verdict"), mark: mark });
    }
    return out;
  }
  function csvCell(v) {
    const s = String(v == null ? "" : v);
    return /[",\r\n]/.test(s) ? '"' + s.replace(/"/g, '""') + '"' : s;
  }
  function marksCsv() {
    const keys = ["row_id", "source_character", "clip", "target", "verdict", "mark"];
    const lines = [keys.join(",")];
    markedRows().forEach((r) => lines.push(keys.map((k) => csvCell(r[k])).join(",")));
    return lines.join("\r\n") + "\r\n";
  }
  function marksJson() {
    return JSON.stringify({ title: DATA.title, page_key: DATA.page_key, exported: new Date().toISOString(),
      marks: markedRows() }, null, 1);
  }
  function download(text, name, type) {
    const url = URL.createObjectURL(new Blob([text], { type: type }));
    const a = document.createElement("a");
    a.href = url; a.download = name;
    document.body.appendChild(a); a.click(); a.remove();
    setTimeout(() => URL.revokeObjectURL(url), 1000);
  }

  // ------------------------------------------------------------------ table
  function esc(s) {
    return String(s).replace(/&/g, "&amp;").replace(/</g, "&lt;").replace(/>/g, "&gt;").replace(/"/g, "&quot;");
  }
  function fmt(v) {
    if (v === null || v === undefined) return "";
    const a = Math.abs(v);
    if (a !== 0 && (a >= 1e5 || a < 1e-3)) return v.toExponential(2);
    return String(Number(v.toPrecision(3)));
  }
  function markButtons(i) {
    const m = markOf(i);
    return '<button class="mark accepted' + (m === "accepted" ? " on" : "") + '" data-mark="accepted" title="accept">&#10003;</button> '
      + '<button class="mark rejected' + (m === "rejected" ? " on" : "") + '" data-mark="rejected" title="reject">&#10007;</button>';
  }
  function rowHtml(i) {
    const r = ROWS[i];
    let html = '<tr data-i="' + i + '" title="' + esc(r[0]) + '"' + (r[1] < 0 ? ' class="no-motion"' : "") + ">";
    COLS.forEach((c, k) => {
      const v = r[k + 2];
      if (c.kind === "number") html += '<td class="num">' + fmt(v) + "</td>";
      else if (c.key === "verdict") html += '<td><span class="verdict verdict-' + esc(v) + '">' + esc(v) + "</span></td>";
      else html += '<td class="' + esc(c.key) + '">' + esc(v) + "</td>";
    });
    return html + '<td class="marks">' + markButtons(i) + "</td></tr>";
  }
  function compare(key) {
    const dir = state.sortDir;
    if (key === "mark") return (a, b) => cmpText(markOf(a), markOf(b), dir) || a - b;
    const k = VALUE[key];
    if (COLS[k - 2].kind === "number") {
      return (a, b) => {
        const x = ROWS[a][k], y = ROWS[b][k];
        if (x === null || y === null) return (x === null) - (y === null) || a - b;  // nulls last, either way
        return (x - y) * dir || a - b;
      };
    }
    return (a, b) => cmpText(ROWS[a][k], ROWS[b][k], dir) || a - b;
  }
  function cmpText(x, y, dir) {
    if (x === "" || y === "") return (x === "") - (y === "");
    return collator.compare(x, y) * dir;
  }
  function refresh(keepPage) {
    const f = state.filters;
    const clipText = f.clip.toLowerCase();
    const order = [];
    for (let i = 0; i < ROWS.length; i++) {
      if (f.verdict && field(i, "verdict") !== f.verdict) continue;
      if (f.target && field(i, "target") !== f.target) continue;
      if (f.source_character && field(i, "source_character") !== f.source_character) continue;
      if (f.mark && (f.mark === "unmarked" ? markOf(i) !== "" : markOf(i) !== f.mark)) continue;
      if (clipText && String(field(i, "clip")).toLowerCase().indexOf(clipText) < 0) continue;
      order.push(i);
    }
    if (state.sortKey) order.sort(compare(state.sortKey));
    state.order = order;
    if (!keepPage) state.page = 0;
    state.page = Math.max(0, Math.min(state.page, Math.ceil(order.length / PAGE) - 1));
    renderPage();
  }
  function renderPage() {
    const start = state.page * PAGE, end = Math.min(state.order.length, start + PAGE);
    const parts = [];
    for (let k = start; k < end; k++) parts.push(rowHtml(state.order[k]));
    $("rows").innerHTML = parts.join("");
    highlightCurrent();
    document.querySelectorAll("thead th").forEach((th) => {
      th.classList.toggle("sorted-asc", th.dataset.key === state.sortKey && state.sortDir > 0);
      th.classList.toggle("sorted-desc", th.dataset.key === state.sortKey && state.sortDir < 0);
    });
    const pages = Math.max(1, Math.ceil(state.order.length / PAGE));
    $("page").textContent = "page " + (state.page + 1) + " of " + pages;
    $("prev-page").disabled = state.page === 0;
    $("next-page").disabled = state.page >= pages - 1;
    updateCount();
  }
  function updateCount() {
    const start = state.page * PAGE, shown = state.order.length;
    const n = Object.keys(marks).length;
    $("count").textContent = (shown ? (start + 1) + "\u2013" + Math.min(shown, start + PAGE) + " of " : "")
      + shown.toLocaleString() + " row" + (shown === 1 ? "" : "s") + " shown"
      + (shown !== ROWS.length ? " (" + ROWS.length.toLocaleString() + " in all)" : "")
      + ", " + n + " marked" + (storageNote ? " \u2014 " + storageNote : "");
  }
  function highlightCurrent() {
    document.querySelectorAll("tbody tr.current").forEach((tr) => tr.classList.remove("current"));
    const tr = document.querySelector('tbody tr[data-i="' + state.current + '"]');
    if (tr) tr.classList.add("current");
  }
  function selectHtml(id, label, key) {
    if (!(key in VALUE)) return "";
    const counts = new Map();
    for (let i = 0; i < ROWS.length; i++) { const v = field(i, key); counts.set(v, (counts.get(v) || 0) + 1); }
    const values = Array.from(counts.keys()).sort(collator.compare);
    return '<label>' + label + '<select id="' + id + '" data-filter="' + key + '"><option value="">all</option>'
      + values.map((v) => '<option value="' + esc(v) + '">' + esc(v || "(none)") + " (" + counts.get(v) + ")</option>").join("")
      + "</select></label>";
  }
  function buildTable() {
    $("controls").innerHTML = selectHtml("f-verdict", "verdict", "verdict") + selectHtml("f-target", "target", "target")
      + selectHtml("f-source", "source", "source_character")
      + '<label>mark<select id="f-mark" data-filter="mark"><option value="">all</option><option value="unmarked">unmarked</option>'
      + '<option value="accepted">accepted</option><option value="rejected">rejected</option></select></label>'
      + '<label>clip<input id="f-clip" type="search" placeholder="contains" size="14"></label>'
      + '<span id="count"></span><span class="spacer"></span>'
      + '<button id="export-csv" title="the marked rows: row_id, source_character, clip, target, verdict, mark">Export marks (CSV)</button>'
      + '<button id="export-json" title="the marked rows, as JSON">Export marks (JSON)</button>';
    const head = COLS.map((c) => '<th data-key="' + esc(c.key) + '" title="' + esc(c.description) + '">' + esc(c.label) + "</th>");
    head.push('<th data-key="mark" title="your mark: accepted or rejected (kept in this browser)">mark</th>');
    $("table-area").innerHTML = '<table id="table"><thead><tr>' + head.join("") + '</tr></thead><tbody id="rows"></tbody></table>'
      + '<div id="pager"><button id="prev-page">&#9664; previous</button><span id="page"></span>'
      + '<button id="next-page">next &#9654;</button><span class="keys">click a row to play it</span></div>';
    document.querySelector("thead").addEventListener("click", (e) => {
      const th = e.target.closest("th");
      if (!th) return;
      sortBy(th.dataset.key);
    });
    $("rows").addEventListener("click", (e) => {
      const tr = e.target.closest("tr");
      if (!tr) return;
      const i = Number(tr.dataset.i);
      const button = e.target.closest("button.mark");
      if (button) setMark(i, button.dataset.mark); else openRow(i);
    });
    document.querySelectorAll("#controls select").forEach((s) => s.addEventListener("change", () => {
      state.filters[s.dataset.filter] = s.value; refresh(false);
    }));
    $("f-clip").addEventListener("input", (e) => { state.filters.clip = e.target.value; refresh(false); });
    $("prev-page").addEventListener("click", () => { state.page--; renderPage(); });
    $("next-page").addEventListener("click", () => { state.page++; renderPage(); });
    $("export-csv").addEventListener("click", () => download(marksCsv(), "review-marks.csv", "text/csv"));
    $("export-json").addEventListener("click", () => download(marksJson(), "review-marks.json", "application/json"));
  }
  function sortBy(key) {
    if (state.sortKey === key) state.sortDir = -state.sortDir; else { state.sortKey = key; state.sortDir = 1; }
    refresh(false);
  }

  // ------------------------------------------------------------------ clips
  const clips = new Map();    // asset n -> decoded clip (the last CACHE opened)
  const waiting = new Map();  // asset n -> callbacks
  const CACHE = 48;
  window.palumReviewClip = function (n, body) {
    const clip = decodeClip(body);
    clips.set(n, clip);
    while (clips.size > CACHE) clips.delete(clips.keys().next().value);
    const callbacks = waiting.get(n) || [];
    waiting.delete(n);
    callbacks.forEach((cb) => cb(clip));
  };
  function requestClip(n, cb) {
    if (clips.has(n)) { cb(clips.get(n)); return; }
    if (waiting.has(n)) { waiting.get(n).push(cb); return; }
    waiting.set(n, [cb]);
    const script = document.createElement("script");
    script.src = "clips/" + n + ".js";
    script.onload = () => script.remove();
    script.onerror = () => {
      script.remove();
      const callbacks = waiting.get(n) || [];
      waiting.delete(n);
      callbacks.forEach((c) => c(null));
    };
    document.head.appendChild(script);
  }
  function decodeFigure(f) {
    const bin = atob(f.q), count = bin.length >> 1, J = f.parents.length;
    const pos = new Float32Array(count);
    let floor = Infinity, top = -Infinity;
    for (let i = 0; i < count; i++) {
      const q = bin.charCodeAt(2 * i) | (bin.charCodeAt(2 * i + 1) << 8), a = i % 3;
      const v = f.lo[a] + (q / 65535) * f.span[a];
      pos[i] = v;
      if (a === 1) { if (v < floor) floor = v; if (v > top) top = v; }
    }
    const root = Math.max(0, f.parents.indexOf(-1));
    return { name: f.name, height: f.height > 0 ? f.height : Math.max(top - floor, 1e-6), parents: f.parents,
      groups: f.groups, frames: count / (3 * J), joints: J, pos: pos, floor: floor, root: root };
  }
  function decodeClip(body) {
    return { fps: body.fps, frames: body.frames, figures: body.figures.map(decodeFigure) };
  }

  // ------------------------------------------------------------------ player
  const PW = 380, PH = 400, HEADER = 24;
  const YAW = 35 * Math.PI / 180, ELEV = 15 * Math.PI / 180;  // palum.evaluate.render's three-quarter view
  const RIGHT = [Math.cos(YAW), 0, -Math.sin(YAW)];
  const UP = [-Math.sin(YAW) * Math.sin(ELEV), Math.cos(ELEV), -Math.cos(YAW) * Math.sin(ELEV)];
  const TOWARD = [Math.sin(YAW) * Math.cos(ELEV), Math.sin(ELEV), Math.cos(YAW) * Math.cos(ELEV)];
  const player = { clip: null, frame: 0, playing: false, loop: true, t0: 0, f0: 0, built: false };

  function buildPlayer() {
    const legend = DATA.group_names.map((g, k) => '<span style="color:' + COLOURS[k] + '">' + esc(g.replace("_", " ")) + "</span>").join("");
    $("player").innerHTML = '<div class="title" id="p-title"></div><div id="p-body"></div>'
      + '<div class="bar" id="p-bar"><button id="p-play">&#9654; play</button>'
      + '<input id="p-scrub" type="range" min="0" max="0" value="0" step="1">'
      + '<label><input id="p-loop" type="checkbox" checked> loop</label><span id="p-frame">frame 0/0</span>'
      + '<button id="p-accept" class="mark accepted">&#10003; accept</button><button id="p-reject" class="mark rejected">&#10007; reject</button>'
      + '<button id="p-prev">&#9664; previous row</button><button id="p-next">next row &#9654;</button><button id="p-close">close</button></div>'
      + '<div class="legend">' + legend + '</div>'
      + '<div class="keys">keys: space play / pause, &larr; &rarr; a frame, j / k next / previous row, a accept, r reject, esc close</div>';
    $("p-play").addEventListener("click", () => setPlaying(!player.playing));
    $("p-scrub").addEventListener("input", (e) => { setPlaying(false); showFrame(Number(e.target.value)); });
    $("p-loop").addEventListener("change", (e) => { player.loop = e.target.checked; });
    $("p-accept").addEventListener("click", () => { if (state.current >= 0) setMark(state.current, "accepted"); });
    $("p-reject").addEventListener("click", () => { if (state.current >= 0) setMark(state.current, "rejected"); });
    $("p-prev").addEventListener("click", () => step(-1));
    $("p-next").addEventListener("click", () => step(1));
    $("p-close").addEventListener("click", closePlayer);
    player.built = true;
  }
  function openRow(i) {
    if (!player.built) buildPlayer();
    state.current = i;
    highlightCurrent();
    setPlaying(false);
    player.clip = null;
    const r = ROWS[i];
    $("player").hidden = false;
    playerHeight();
    $("p-title").textContent = [field(i, "source_character"), field(i, "clip")].filter(Boolean).join(": ")
      + " \u2192 " + field(i, "target") + "   [" + field(i, "verdict") + "]" + (field(i, "flags") ? "  " + field(i, "flags") : "");
    updatePlayerMarks();
    const canPlay = r[1] >= 0;
    ["p-play", "p-scrub", "p-loop"].forEach((id) => { $(id).disabled = !canPlay; });
    if (!canPlay) {
      $("p-body").innerHTML = '<div class="message">This row has no motion to show (an error row).</div>';
      $("p-frame").textContent = "no motion";
      return;
    }
    $("p-body").innerHTML = '<div class="message">loading\u2026</div>';
    requestClip(r[1], (clip) => {
      if (state.current !== i) return;
      if (!clip) { $("p-body").innerHTML = '<div class="message">clips/' + r[1] + '.js is missing.</div>'; return; }
      player.clip = clip;
      $("p-body").innerHTML = '<canvas id="p-canvas"></canvas>';
      const canvas = $("p-canvas"), dpr = window.devicePixelRatio || 1;
      canvas.width = Math.round(2 * PW * dpr); canvas.height = Math.round(PH * dpr);
      canvas.style.width = 2 * PW + "px"; canvas.style.height = PH + "px";
      $("p-scrub").max = String(clip.frames - 1);
      playerHeight();
      showFrame(0);
      setPlaying(true);
      const k = state.order.indexOf(i);  // fetch the next row ahead
      if (k >= 0 && k + 1 < state.order.length && ROWS[state.order[k + 1]][1] >= 0) requestClip(ROWS[state.order[k + 1]][1], () => {});
    });
  }
  function closePlayer() { setPlaying(false); $("player").hidden = true; state.current = -1; highlightCurrent(); playerHeight(); }
  function playerHeight() {  // the table's sticky header sits below the sticky player
    const el = $("player");
    document.documentElement.style.setProperty("--player-h", el.hidden ? "0px" : el.offsetHeight + 8 + "px");
  }
  function step(d) {
    const k = state.order.indexOf(state.current) + d;
    if (k < 0 || k >= state.order.length) return;
    const page = Math.floor(k / PAGE);
    if (page !== state.page) { state.page = page; renderPage(); }
    openRow(state.order[k]);
  }
  function updatePlayerMarks() {
    const m = state.current >= 0 ? markOf(state.current) : "";
    $("p-accept").classList.toggle("on", m === "accepted");
    $("p-reject").classList.toggle("on", m === "rejected");
  }
  function setPlaying(on) {
    if (on && !player.clip) on = false;
    if (on && player.frame >= player.clip.frames - 1 && !player.loop) player.frame = 0;
    player.playing = on;
    if (player.built) $("p-play").innerHTML = on ? "&#10074;&#10074; pause" : "&#9654; play";
    if (on) { player.t0 = performance.now(); player.f0 = player.frame; requestAnimationFrame(tick); }
  }
  function tick(now) {
    if (!player.playing || !player.clip) return;
    const clip = player.clip;
    let f = player.f0 + Math.floor(((now - player.t0) / 1000) * clip.fps);
    if (f >= clip.frames) {
      if (player.loop) f %= clip.frames;
      else { f = clip.frames - 1; showFrame(f); setPlaying(false); return; }
    }
    if (f !== player.frame) showFrame(f);
    requestAnimationFrame(tick);
  }
  function showFrame(f) {
    const clip = player.clip;
    if (!clip) return;
    player.frame = Math.max(0, Math.min(clip.frames - 1, f));
    $("p-scrub").value = String(player.frame);
    $("p-frame").textContent = "frame " + (player.frame + 1) + "/" + clip.frames + "  (" + Number(clip.fps.toPrecision(3)) + " fps)";
    draw();
  }
  function niceStep(extent) {
    const raw = Math.max(extent, 1e-9) / 4, power = Math.pow(10, Math.floor(Math.log10(raw)));
    for (const m of [1, 2, 5, 10]) if (raw <= m * power) return m * power;
    return 10 * power;
  }
  function draw() {
    const canvas = $("p-canvas");
    if (!canvas || !player.clip) return;
    const ctx = canvas.getContext("2d"), dpr = canvas.width / (2 * PW);
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.fillStyle = "#fff";
    ctx.fillRect(0, 0, 2 * PW, PH);
    player.clip.figures.forEach((fig, k) => drawFigure(ctx, fig, k, k === 0 ? "source" : "output"));
    ctx.strokeStyle = "rgb(160,160,160)"; ctx.lineWidth = 1;
    ctx.beginPath(); ctx.moveTo(PW + 0.5, 0); ctx.lineTo(PW + 0.5, PH); ctx.stroke();
  }
  function drawFigure(ctx, fig, k, role) {
    const ox = k * PW, f = Math.min(player.frame, fig.frames - 1), base = f * fig.joints * 3, p = fig.pos;
    const bodyH = PH - HEADER - 8, scale = (0.72 * bodyH) / fig.height;
    const cx = p[base + 3 * fig.root], cy = fig.floor, cz = p[base + 3 * fig.root + 2];
    const x0 = ox + PW / 2, y0 = HEADER + 0.82 * bodyH;
    const px = (x, y, z) => {
      const dx = x - cx, dy = y - cy, dz = z - cz;
      return [x0 + scale * (dx * RIGHT[0] + dy * RIGHT[1] + dz * RIGHT[2]), y0 - scale * (dx * UP[0] + dy * UP[1] + dz * UP[2])];
    };
    ctx.save();
    ctx.beginPath(); ctx.rect(ox, 0, PW, PH); ctx.clip();
    // floor grid around the root, in world coordinates: it scrolls as the character travels
    const stepLen = niceStep(fig.height), reach = 0.6 * fig.height;
    const lx = cx - reach, hx = cx + reach, lz = cz - reach, hz = cz + reach;
    ctx.strokeStyle = "rgb(225,225,225)"; ctx.lineWidth = 1; ctx.beginPath();
    for (let g = Math.ceil(lx / stepLen) * stepLen; g <= hx + 1e-9; g += stepLen) { line(ctx, px(g, cy, lz), px(g, cy, hz)); }
    for (let g = Math.ceil(lz / stepLen) * stepLen; g <= hz + 1e-9; g += stepLen) { line(ctx, px(lx, cy, g), px(hx, cy, g)); }
    ctx.stroke();
    ctx.strokeStyle = "rgb(160,160,160)"; ctx.beginPath();
    const corners = [px(lx, cy, lz), px(hx, cy, lz), px(hx, cy, hz), px(lx, cy, hz)];
    ctx.moveTo(corners[0][0], corners[0][1]); corners.slice(1).forEach((c) => ctx.lineTo(c[0], c[1])); ctx.closePath(); ctx.stroke();
    // bones far to near, then joints far to near; a bone takes its child joint's colour
    const screen = [], depth = [];
    for (let j = 0; j < fig.joints; j++) {
      const x = p[base + 3 * j], y = p[base + 3 * j + 1], z = p[base + 3 * j + 2];
      screen.push(px(x, y, z));
      depth.push((x - cx) * TOWARD[0] + (y - cy) * TOWARD[1] + (z - cz) * TOWARD[2]);
    }
    const bones = [];
    for (let j = 0; j < fig.joints; j++) if (fig.parents[j] >= 0) bones.push(j);
    bones.sort((a, b) => depth[a] + depth[fig.parents[a]] - depth[b] - depth[fig.parents[b]]);
    ctx.lineWidth = 3; ctx.lineCap = "round";
    for (const j of bones) {
      ctx.strokeStyle = COLOURS[fig.groups[j] % COLOURS.length];
      ctx.beginPath(); line(ctx, screen[fig.parents[j]], screen[j]); ctx.stroke();
    }
    const joints = Array.from({ length: fig.joints }, (_, j) => j).sort((a, b) => depth[a] - depth[b]);
    ctx.lineWidth = 1; ctx.strokeStyle = "rgb(40,40,40)";
    for (const j of joints) {
      ctx.fillStyle = COLOURS[fig.groups[j] % COLOURS.length];
      ctx.beginPath(); ctx.arc(screen[j][0], screen[j][1], 3, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
    }
    ctx.fillStyle = "#fff"; ctx.fillRect(ox, 0, PW, HEADER - 2);
    ctx.fillStyle = "rgb(20,20,20)"; ctx.font = "13px sans-serif"; ctx.textBaseline = "top";
    ctx.fillText(role + ": " + fig.name, ox + 6, 5, PW - 12);
    ctx.restore();
  }
  function line(ctx, a, b) { ctx.moveTo(a[0], a[1]); ctx.lineTo(b[0], b[1]); }

  document.addEventListener("keydown", (e) => {
    if (e.target.closest && e.target.closest("input, select, textarea") || e.ctrlKey || e.metaKey || e.altKey) return;
    if (e.key === " " && e.target.closest && e.target.closest("button")) return;  // the button's own click
    if (!player.built || $("player").hidden) return;
    const keys = {
      " ": () => setPlaying(!player.playing), ArrowLeft: () => { setPlaying(false); showFrame(player.frame - 1); },
      ArrowRight: () => { setPlaying(false); showFrame(player.frame + 1); }, j: () => step(1), k: () => step(-1),
      a: () => setMark(state.current, "accepted"), r: () => setMark(state.current, "rejected"), Escape: closePlayer,
    };
    if (keys[e.key] && state.current >= 0) { e.preventDefault(); keys[e.key](); }
  });

  window.palumReview = { state: state, player: player, marks: marks, open: openRow, sortBy: sortBy, setMark: setMark,
    marksCsv: marksCsv, marksJson: marksJson, rowCount: ROWS.length, renderedAt: null };
  if (ROWS.length) {
    buildTable();
    refresh(false);
  }
  window.palumReview.renderedAt = performance.now();
})();
