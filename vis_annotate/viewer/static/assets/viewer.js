/* vis-annotate viewer: a static app over the files `vis-annotate view` writes (no build step).
 *
 * Data arrive as scripts that call VisViewer.dataset({...}) (data/index.js) and
 * VisViewer.sequence({...}) (seq/<dir>/data.js): browsers refuse fetch() of local files, scripts
 * load from disk and over HTTP alike. The location hash holds the view (#seq=NAME&t=FRAME&track=ID),
 * so a link or a reload shows the same frame.
 */
"use strict";

const VisViewer = (() => {
  const SVG = "http://www.w3.org/2000/svg";
  const MATCHED = 1;
  const INTERPOLATED = 2;

  const state = {
    dataset: null,
    seq: null, // the shown sequence's data (see prepare())
    entry: null, // its entry in the dataset index
    t: 0,
    track: null,
    playing: false,
    timer: null,
    reviewIndex: -1,
    loaded: {},
    waiting: {},
    edits: [], // pending edits, all sequences, in the order made (the EDITS.json list)
    zoom: { s: 1, x: 0, y: 0 },
  };

  const $ = (id) => document.getElementById(id);

  function el(tag, attrs = {}, ...children) {
    const node = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs)) {
      if (v === null || v === undefined || v === false) continue;
      if (k === "class") node.className = v;
      else if (k === "text") node.textContent = v;
      else if (k.startsWith("on")) node.addEventListener(k.slice(2), v);
      else node.setAttribute(k, v === true ? "" : v);
    }
    for (const c of children) if (c !== null && c !== undefined) node.append(c);
    return node;
  }

  function svgEl(tag, attrs = {}) {
    const node = document.createElementNS(SVG, tag);
    for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, v);
    return node;
  }

  /* Scroll `container` (only it, not the page) so that `item` is in view. */
  function reveal(container, item) {
    if (!item) return;
    const box = container.getBoundingClientRect();
    const r = item.getBoundingClientRect();
    if (r.top < box.top) container.scrollTop -= box.top - r.top;
    else if (r.bottom > box.bottom) container.scrollTop += r.bottom - box.bottom;
  }

  const fmt = (x, digits = 1) => (x === null || x === undefined ? "–" : Number(x).toFixed(digits));
  const doubtColor = (d) => `hsl(${Math.round(48 - 48 * d)}, 92%, ${Math.round(62 - 10 * d)}%)`;
  const plural = (n, word) => `${n} ${word}${n === 1 ? "" : "s"}`;

  /* ---------- the dataset ---------- */

  function dataset(data) {
    state.dataset = data;
    renderHeader(data);
    renderSequenceList(data);
    bindControls();
    window.addEventListener("hashchange", route);
    route();
  }

  function missing() {
    showEmpty("No viewer data next to this page: write it with `vis-annotate view OUT` and open OUT/viewer/index.html.");
  }

  function showEmpty(text) {
    $("sequence-view").hidden = true;
    const box = $("empty-state");
    box.hidden = false;
    box.textContent = text;
  }

  function renderHeader(data) {
    $("dataset-title").textContent = data.title;
    $("dataset-title").title = data.path + (data.written ? `\nannotated ${data.written}` : "");
    const t = data.totals;
    $("dataset-totals").textContent =
      `${plural(t.sequences, "sequence")} · ${plural(t.frames, "frame")} · ${plural(t.tracks, "track")}` +
      (data.failed.length ? ` · ${data.failed.length} failed` : "") +
      ` · ${t.review} to review`;
    const config = $("dataset-config");
    config.replaceChildren(
      ...Object.entries(data.config).map(([k, v]) => el("span", { class: "chip", text: `${k} ${v}` })),
    );
    if (!data.has_manifest) config.append(el("span", { class: "chip warn", text: "no manifest.json" }));
  }

  const ORDERS = {
    name: (a, b) => (a.name < b.name ? -1 : a.name > b.name ? 1 : 0),
    doubt: (a, b) => (b.max_doubt ?? -1) - (a.max_doubt ?? -1) || ORDERS.name(a, b),
    review: (a, b) => (b.review ?? -1) - (a.review ?? -1) || ORDERS.name(a, b),
    tracks: (a, b) => b.tracks - a.tracks || ORDERS.name(a, b),
  };

  function renderSequenceList(data) {
    const list = $("sequence-list");
    $("sequence-count").textContent = data.sequences.length;
    const sorted = [...data.sequences].sort(ORDERS[$("sequence-sort").value] || ORDERS.name);
    list.replaceChildren(
      ...sorted.map((s) => {
        const classes = Object.entries(s.tracks_per_class).map(([name, n]) =>
          el("span", { class: "chip small", text: `${n} ${name}` }),
        );
        const badge =
          s.review === null
            ? el("span", { class: "badge none", title: "no review list in manifest.json", text: "–" })
            : el("span", {
                class: "badge",
                title: `${s.review} review entries, worst doubt ${fmt(s.max_doubt, 2)}`,
                style: s.review ? `background:${doubtColor(s.max_doubt)}` : null,
                text: s.review,
              });
        return el(
          "li",
          {},
          el(
            "a",
            { class: "seq-item", href: "#" + new URLSearchParams({ seq: s.name }), "data-seq": s.name },
            el("div", { class: "seq-line" }, el("span", { class: "seq-title", text: s.name }),
              s.split ? el("span", { class: `split ${s.split}`, text: s.split }) : null, badge),
            el("div", {
              class: "seq-meta",
              text: `${s.frames} frames · ${plural(s.tracks, "track")} · mean ${fmt(s.mean_track_length)} f`,
            }),
            el("div", { class: "seq-classes" }, ...classes),
          ),
        );
      }),
    );
    filterSequences();
    if (state.seq) markCurrentSequence();
    const failed = $("failed-list");
    $("failed-block").hidden = !data.failed.length;
    $("failed-count").textContent = data.failed.length;
    failed.replaceChildren(
      ...data.failed.map((f) =>
        el("li", { class: "failed-item", "data-seq": f.name, title: f.error },
          el("div", { class: "seq-title", text: f.name }), el("div", { class: "error", text: f.error })),
      ),
    );
  }

  function filterSequences() {
    const q = $("sequence-filter").value.toLowerCase();
    for (const a of document.querySelectorAll("#sequence-list .seq-item")) {
      a.parentElement.hidden = !a.dataset.seq.toLowerCase().includes(q);
    }
  }

  function markCurrentSequence() {
    for (const a of document.querySelectorAll(".seq-item")) a.classList.toggle("current", a.dataset.seq === state.seq.name);
  }

  /* ---------- routing and loading ---------- */

  function readHash() {
    const p = new URLSearchParams(location.hash.slice(1));
    const num = (key) => (p.has(key) && p.get(key) !== "" && !isNaN(+p.get(key)) ? +p.get(key) : null);
    return { seq: p.get("seq"), t: num("t"), track: num("track") };
  }

  function writeHash() {
    const p = new URLSearchParams({ seq: state.seq.name, t: state.t });
    if (state.track !== null) p.set("track", state.track);
    history.replaceState(null, "", "#" + p);
  }

  async function route() {
    const want = readHash();
    const seqs = state.dataset.sequences;
    if (!seqs.length) return showEmpty("This dataset has no annotated sequence.");
    const entry = seqs.find((s) => s.name === want.seq) || seqs[0];
    if (!state.seq || state.seq.name !== entry.name) {
      stop();
      let data;
      try {
        data = await loadSequence(entry);
      } catch (err) {
        return showEmpty(String(err.message || err));
      }
      showSequence(entry, data);
    }
    state.track = state.seq.trackById.has(want.track) ? want.track : null;
    goTo(want.t === null ? state.t : want.t);
  }

  function loadSequence(entry) {
    if (state.loaded[entry.name]) return Promise.resolve(state.loaded[entry.name]);
    return new Promise((resolve, reject) => {
      state.waiting[entry.name] = resolve;
      const script = el("script", { src: `seq/${encodeURIComponent(entry.dir)}/data.js` });
      script.onerror = () => reject(new Error(`Cannot load viewer/seq/${entry.dir}/data.js: write the viewer again.`));
      document.head.append(script);
    });
  }

  function sequence(data) {
    prepare(data);
    state.loaded[data.name] = data;
    const resolve = state.waiting[data.name];
    delete state.waiting[data.name];
    if (resolve) resolve(data);
  }

  /* Lookups built once per sequence: each track's state per frame, the review entries' order. */
  function prepare(data) {
    const n = data.stems.length;
    data.trackById = new Map();
    for (const track of data.tracks) {
      track.state = new Uint8Array(n);
      for (const [a, b] of track.matched) track.state.fill(MATCHED, a, b + 1);
      for (const [a, b] of track.interpolated || []) track.state.fill(INTERPOLATED, a, b + 1);
      data.trackById.set(track.id, track);
    }
    data.baseById = data.trackById;
    (data.review || []).forEach((entry, i) => (entry.index = i));
    rebuildPreview(data);
  }

  /* ---------- one sequence ---------- */

  function showSequence(entry, data) {
    state.seq = data;
    state.entry = entry;
    state.t = 0;
    state.track = null;
    state.reviewIndex = -1;
    $("empty-state").hidden = true;
    $("sequence-view").hidden = false;
    markCurrentSequence();

    $("seq-name").textContent = data.name;
    const [w, h] = data.source_size;
    $("seq-stats").replaceChildren(
      ...[
        `${data.stems.length} frames`,
        `${w}×${h}`,
        plural(data.tracks.length, "track"),
        ...Object.entries(entry.tracks_per_class).map(([name, k]) => `${k} ${name}`),
        `mean length ${fmt(entry.mean_track_length)} frames`,
        entry.occluded_fraction === null || entry.occluded_fraction === undefined
          ? null
          : `${fmt(100 * entry.occluded_fraction)}% occluded`,
        entry.split ? `${entry.split} split` : null,
      ]
        .filter(Boolean)
        .map((text) => el("span", { class: "stat", text })),
    );

    $("stage").style.aspectRatio = `${w} / ${h}`;
    $("stage").style.maxWidth = `calc(72vh * ${w / h})`; // tall videos stay on screen
    $("masks").setAttribute("viewBox", `0 0 ${w} ${h}`);
    const scrubber = $("scrubber");
    scrubber.max = data.stems.length - 1;
    $("frame-count").textContent = data.stems.length - 1;
    $("flow-legend-text").textContent = `full colour = ${fmt(data.flow_scale)} px (99th percentile of the sequence)`;
    $("interpolation-note").hidden = data.interpolation_known;
    renderTimeline();
    renderReview();
  }

  const base = () => `seq/${encodeURIComponent(state.entry.dir)}/`;
  const fileUrl = (sub, t, ext) => `${base()}${sub}/${encodeURIComponent(state.seq.stems[t])}.${ext}`;

  function goTo(t) {
    const seq = state.seq;
    const n = seq.stems.length;
    state.t = Math.max(0, Math.min(n - 1, Math.round(t) || 0));
    const last = state.t === n - 1;

    $("frame").src = fileUrl("frame", state.t, "jpg");
    const occlusion = $("occlusion");
    occlusion.hidden = !$("toggle-occlusion").checked || last;
    if (!occlusion.hidden) occlusion.src = fileUrl("occlusion", state.t, "png");
    const showFlow = $("toggle-flow").checked;
    $("flow-panel").hidden = !showFlow;
    if (showFlow) {
      $("flow").hidden = last;
      $("flow-none").hidden = !last;
      $("flow-legend").hidden = last;
      if (!last) $("flow").src = fileUrl("flow", state.t, "jpg");
    }
    if (state.playing) preload(state.t + 1, 4);

    drawMasks();
    const index = $("frame-index");
    index.textContent = state.t;
    index.dataset.frame = state.t;
    $("frame-stem").textContent = seq.stems[state.t];
    $("scrubber").value = state.t;
    $("timeline").style.setProperty("--frac", (state.t + 0.5) / n);
    for (const li of document.querySelectorAll(".review-item")) li.classList.toggle("here", +li.dataset.frame === state.t);
    updateSelection();
    updateEditTools();
    writeHash();
  }

  function preload(from, count) {
    for (let t = from; t < Math.min(from + count, state.seq.stems.length); t++) {
      new Image().src = fileUrl("frame", t, "jpg");
    }
  }

  function drawMasks() {
    const svg = $("masks");
    const showMasks = $("toggle-masks").checked;
    const showIds = $("toggle-ids").checked;
    svg.replaceChildren();
    svg.classList.toggle("has-selection", state.track !== null);
    svg.classList.toggle("no-fill", !showMasks);
    const [w] = state.seq.source_size;
    // Labels are sized in screen pixels: 12 px whatever the frame's size on screen.
    const unit = w / Math.max(1, (svg.clientWidth || w) * state.zoom.s);
    const fontSize = 12 * unit;
    const labels = [];
    let present = false;
    for (const [orig, polygons] of state.seq.frames[state.t]) {
      const id = ownerAt(state.seq, orig, state.t);
      if (!id) continue; // deleted by a pending edit
      const track = state.seq.trackById.get(id);
      const selected = id === state.track;
      present = present || selected;
      let d = "";
      let x0 = Infinity;
      let y0 = Infinity;
      // Vertices are pixel indices: their centres are half a pixel in.
      for (const p of polygons) {
        for (let i = 0; i < p.length; i += 2) {
          d += (i ? "L" : "M") + (p[i] + 0.5) + " " + (p[i + 1] + 0.5);
          x0 = Math.min(x0, p[i]);
          y0 = Math.min(y0, p[i + 1]);
        }
        d += "Z";
      }
      const kind = track.state[state.t] === INTERPOLATED ? " interpolated" : "";
      if (showMasks || selected) {
        const path = svgEl("path", {
          d,
          fill: track.color,
          stroke: track.color,
          class: `mask${selected ? " selected" : ""}${kind}`,
          "data-track": id,
        });
        path.addEventListener("click", (e) => {
          e.stopPropagation();
          select(id === state.track ? null : id);
        });
        svg.append(path);
      }
      if (showIds) labels.push({ id, track, x0, y0, selected, kind });
    }
    for (const { id, track, x0, y0, selected, kind } of labels) {
      const text = `${id} ${track.class_name}${kind ? " (interp.)" : ""}`;
      const tw = text.length * fontSize * 0.62 + 4 * unit;
      const th = fontSize * 1.3;
      const x = Math.min(Math.max(0, x0), w - tw);
      const y = y0 - th >= 0 ? y0 - th : y0;
      const g = svgEl("g", { class: `label${selected ? " selected" : ""}`, "data-track": id });
      g.append(svgEl("rect", { x, y, width: tw, height: th, fill: track.color, rx: 2 * unit }));
      const label = svgEl("text", { x: x + 2 * unit, y: y + fontSize * 1.02, "font-size": fontSize });
      label.textContent = text;
      g.append(label);
      g.addEventListener("click", (e) => {
        e.stopPropagation();
        select(id === state.track ? null : id);
      });
      svg.append(g);
    }
    const note = $("stage-note");
    note.hidden = state.track === null || present;
    if (!note.hidden) note.textContent = `track ${state.track} is not in this frame`;
  }

  /* ---------- selection ---------- */

  function select(id, { jump = false } = {}) {
    state.track = id;
    const track = id === null ? null : state.seq.trackById.get(id);
    goTo(jump && track && !track.state[state.t] ? track.first : state.t);
    reveal($("timeline"), document.querySelector(`#track-rows .track-row[data-track="${id}"]`));
  }

  function updateSelection() {
    for (const row of document.querySelectorAll("#track-rows .track-row")) {
      row.classList.toggle("selected", +row.dataset.track === state.track);
    }
    const box = $("selection");
    const track = state.track === null ? null : state.seq.trackById.get(state.track);
    box.hidden = !track;
    if (!track) return;
    let matched = 0;
    let interpolated = 0;
    for (const s of track.state) {
      if (s === MATCHED) matched++;
      else if (s === INTERPOLATED) interpolated++;
    }
    const seen = state.seq.interpolation_known
      ? `${matched} matched · ${interpolated} interpolated`
      : `${matched} frames seen`;
    box.replaceChildren(
      el("span", { class: "swatch", style: `background:${track.color}` }),
      el("b", { text: `track ${track.id}` }),
      el("span", { text: ` ${track.class_name} · frames ${track.first}–${track.last} · ${seen}` }),
      track.flagged.length
        ? el(
            "span",
            { class: "flags", title: "flagged frames: click to go there" },
            ...track.flagged.map((t) => el("button", { text: `⚑ ${t}`, onclick: () => goTo(t) })),
          )
        : el("span", { class: "muted", text: "· nothing flagged" }),
      el("button", { class: "clear", title: "clear the highlight (Esc)", onclick: () => select(null), text: "×" }),
    );
  }

  /* ---------- timeline ---------- */

  function renderTimeline() {
    const seq = state.seq;
    $("track-count").textContent = seq.view.length;
    const rows = $("track-rows");
    rows.replaceChildren(
      ...seq.view.map((track) => {
        const row = el(
          "div",
          { class: "track-row" + (track.edited ? " edited" : ""), "data-track": track.id },
          el(
            "div",
            { class: "track-label", title: `track ${track.id}: ${track.class_name}, ${track.length} frames` },
            el("span", { class: "swatch", style: `background:${track.color}` }),
            el("span", { class: "track-id", text: track.id }),
            el("span", { class: "track-class", text: track.class_name }),
            track.flagged.length ? el("span", { class: "flag-count", text: `⚑${track.flagged.length}` }) : null,
            track.edited ? el("span", { class: "edited-mark", title: "changed by a pending edit", text: "✎" }) : null,
          ),
          el("canvas", { class: "track-bar" }),
        );
        row.querySelector(".track-label").addEventListener("click", () =>
          select(track.id === state.track ? null : track.id, { jump: true }),
        );
        row.querySelector("canvas").addEventListener("click", (e) => {
          state.t = frameAt(e);
          select(track.id);
        });
        return row;
      }),
    );
    if (!seq.view.length) rows.append(el("div", { class: "note", text: "no track in this sequence" }));
    $("timeline-ruler").querySelector("canvas").onclick = (e) => goTo(frameAt(e));
    $("timeline-flags").querySelector("canvas").onclick = (e) => goTo(frameAt(e));
    $("timeline-flags").hidden = !(seq.review && seq.review.length);
    drawTimeline();
  }

  function frameAt(event) {
    const rect = event.target.getBoundingClientRect();
    return Math.floor(((event.clientX - rect.left) / rect.width) * state.seq.stems.length);
  }

  function sizeCanvas(canvas) {
    const ratio = window.devicePixelRatio || 1;
    const w = Math.max(1, Math.round(canvas.clientWidth * ratio));
    const h = Math.max(1, Math.round(canvas.clientHeight * ratio));
    if (canvas.width !== w || canvas.height !== h) {
      canvas.width = w;
      canvas.height = h;
    }
    const ctx = canvas.getContext("2d");
    ctx.clearRect(0, 0, w, h);
    return { ctx, w, h, ratio };
  }

  function drawTimeline() {
    const seq = state.seq;
    if (!seq) return;
    const n = seq.stems.length;
    const xs = (w, t) => (t / n) * w;

    const ruler = sizeCanvas($("timeline-ruler").querySelector("canvas"));
    const steps = [1, 2, 5, 10, 20, 25, 50, 100, 200, 250, 500, 1000, 2000, 5000];
    const step = steps.find((s) => (ruler.w / n) * s >= 44 * ruler.ratio) || 10000;
    ruler.ctx.fillStyle = "#8a93a3";
    ruler.ctx.font = `${10 * ruler.ratio}px system-ui, sans-serif`;
    for (let t = 0; t < n; t += step) {
      const x = xs(ruler.w, t + 0.5);
      ruler.ctx.fillRect(Math.round(x), ruler.h * 0.55, ruler.ratio, ruler.h * 0.45);
      ruler.ctx.fillText(String(t), x + 3 * ruler.ratio, ruler.h * 0.8);
    }

    const flags = sizeCanvas($("timeline-flags").querySelector("canvas"));
    // One bar per review entry, as high as its doubt; the worst of a frame drawn last, on top.
    const tick = Math.min(6 * flags.ratio, Math.max(2 * flags.ratio, flags.w / n));
    for (const entry of [...(seq.review || [])].reverse()) {
      flags.ctx.fillStyle = doubtColor(entry.doubt);
      const hh = flags.h * (0.3 + 0.7 * entry.doubt);
      flags.ctx.fillRect(xs(flags.w, entry.frame + 0.5) - tick / 2, flags.h - hh, tick, hh);
    }

    for (const row of document.querySelectorAll("#track-rows .track-row")) {
      const track = seq.trackById.get(+row.dataset.track);
      const { ctx, w, h, ratio } = sizeCanvas(row.querySelector("canvas"));
      const cw = w / n;
      const gap = cw > 4 * ratio ? ratio : 0;
      ctx.fillStyle = "rgba(255,255,255,0.05)";
      ctx.fillRect(xs(w, track.first), h * 0.45, xs(w, track.last + 1) - xs(w, track.first), h * 0.1);
      ctx.fillStyle = track.color;
      for (const [a, b] of track.matched) ctx.fillRect(xs(w, a), h * 0.15, xs(w, b + 1) - xs(w, a) - gap, h * 0.7);
      for (const [a, b] of track.interpolated || []) {
        const x = xs(w, a);
        const width = xs(w, b + 1) - x - gap;
        ctx.globalAlpha = 0.35;
        ctx.fillRect(x, h * 0.15, width, h * 0.7);
        ctx.globalAlpha = 1;
        ctx.strokeStyle = track.color;
        ctx.lineWidth = ratio;
        ctx.strokeRect(x + ratio / 2, h * 0.15 + ratio / 2, width - ratio, h * 0.7 - ratio);
      }
      ctx.fillStyle = "#ff3b4e";
      for (const t of track.flagged) {
        const x = xs(w, t + 0.5);
        ctx.beginPath();
        ctx.moveTo(x - 4 * ratio, 0);
        ctx.lineTo(x + 4 * ratio, 0);
        ctx.lineTo(x, 6 * ratio);
        ctx.closePath();
        ctx.fill();
        ctx.fillRect(x - ratio / 2, 0, ratio, h);
      }
    }
  }

  /* ---------- review ---------- */

  function renderReview() {
    const seq = state.seq;
    const review = seq.review;
    const none = $("review-none");
    const kinds = $("review-kind");
    $("review-count").textContent = review ? review.length : "–";
    none.hidden = !!(review && review.length);
    none.textContent = review
      ? "Nothing flagged in this sequence."
      : "No review list in manifest.json for this sequence (written by an older run).";
    const counts = {};
    for (const entry of review || []) counts[entry.kind] = (counts[entry.kind] || 0) + 1;
    kinds.replaceChildren(
      el("option", { value: "", text: `all kinds (${(review || []).length})` }),
      ...Object.entries(counts)
        .sort((a, b) => b[1] - a[1])
        .map(([kind, k]) => el("option", { value: kind, text: `${kind} (${k})` })),
    );
    kinds.hidden = !(review && review.length);
    kinds.onchange = drawReviewList;
    drawReviewList();
  }

  function visibleReview() {
    const kind = $("review-kind").value;
    return (state.seq.review || []).filter((e) => !kind || e.kind === kind);
  }

  function drawReviewList() {
    $("review-list").replaceChildren(
      ...visibleReview().map((entry) => {
        const detail = Object.entries(entry.detail)
          .map(([k, v]) => `${k} ${Number.isInteger(v) ? v : Number(v).toPrecision(3)}`)
          .join(" · ");
        const item = el(
          "li",
          {
            class:
              "review-item" +
              (entry.index === state.reviewIndex ? " current" : "") +
              (entry.frame === state.t ? " here" : "") +
              (answered(entry) ? " answered" : ""),
            "data-index": entry.index,
            "data-frame": entry.frame,
            "data-track": entry.track,
            tabindex: 0,
          },
          el(
            "div",
            { class: "review-line" },
            el("span", { class: "doubt", style: `--d:${entry.doubt};--c:${doubtColor(entry.doubt)}`, title: `doubt ${entry.doubt}` },
              el("i"), el("b", { text: entry.doubt.toFixed(2) })),
            el("span", { class: "kind", text: entry.kind }),
            el("span", { class: "where", text: `track ${entry.track} · frame ${entry.frame}` }),
          ),
          el("div", { class: "message", text: entry.message }),
          detail ? el("div", { class: "detail", text: detail }) : null,
        );
        item.addEventListener("click", () => openReview(entry));
        item.addEventListener("keydown", (e) => e.key === "Enter" && openReview(entry));
        return item;
      }),
    );
  }

  /* Whether a pending edit answers the entry (an accept of it, or an edit made from it). */
  function answered(entry) {
    return state.edits.some(
      (e) =>
        e.sequence === state.seq.name &&
        ((e.op === "accept" && e.track === entry.track && e.frame === entry.frame && (!e.kind || e.kind === entry.kind)) ||
          (e.entry && e.entry.track === entry.track && e.entry.frame === entry.frame && e.entry.kind === entry.kind)),
    );
  }

  function openReview(entry) {
    stop();
    state.reviewIndex = entry.index;
    for (const li of document.querySelectorAll(".review-item")) {
      li.classList.toggle("current", +li.dataset.index === entry.index);
    }
    reveal(document.querySelector(".review-col"), document.querySelector(`.review-item[data-index="${entry.index}"]`));
    state.t = entry.frame;
    const shown = state.seq.baseById.has(entry.track) ? ownerAt(state.seq, entry.track, entry.frame) : 0;
    select(shown || null);
    if (!shown) {
      const note = $("stage-note");
      note.hidden = false;
      note.textContent = `track ${entry.track} is not in the dataset (dropped by the tracker's finish)`;
    }
  }

  function stepReview(direction) {
    const list = visibleReview();
    if (!list.length) return;
    const pos = list.findIndex((e) => e.index === state.reviewIndex);
    const next = pos < 0 ? (direction > 0 ? 0 : list.length - 1) : (pos + direction + list.length) % list.length;
    openReview(list[next]);
  }

  /* ---------- playback and controls ---------- */

  function play() {
    if (state.playing) return stop();
    if (state.t >= state.seq.stems.length - 1) goTo(0);
    state.playing = true;
    $("btn-play").classList.add("playing");
    $("btn-play").setAttribute("aria-label", "pause");
    state.timer = setInterval(() => {
      if (state.t >= state.seq.stems.length - 1) return stop();
      goTo(state.t + 1);
    }, 1000 / +$("fps").value);
  }

  function stop() {
    if (!state.playing) return;
    clearInterval(state.timer);
    state.playing = false;
    $("btn-play").classList.remove("playing");
    $("btn-play").setAttribute("aria-label", "play");
  }

  const EDIT_KEYS = { s: "split", d: "delete_detection", x: "delete_track", g: "merge", w: "swap", a: "accept" };

  let bound = false;
  function bindControls() {
    if (bound) return;
    bound = true;
    const step = (d) => () => {
      stop();
      goTo(state.t + d);
    };
    $("btn-first").onclick = () => (stop(), goTo(0));
    $("btn-prev").onclick = step(-1);
    $("btn-next").onclick = step(1);
    $("btn-last").onclick = () => (stop(), goTo(state.seq.stems.length - 1));
    $("btn-play").onclick = play;
    // Buttons keep no focus after a click, so that space and the arrows stay the player's.
    for (const b of document.querySelectorAll(".transport button")) b.addEventListener("mousedown", (e) => e.preventDefault());
    $("sequence-filter").addEventListener("input", filterSequences);
    $("sequence-sort").addEventListener("change", () => renderSequenceList(state.dataset));
    $("fps").onchange = () => {
      if (state.playing) {
        stop();
        play();
      }
    };
    $("scrubber").addEventListener("input", (e) => {
      stop();
      goTo(+e.target.value);
    });
    for (const name of ["masks", "ids", "flow", "occlusion"]) {
      $(`toggle-${name}`).addEventListener("change", () => goTo(state.t));
    }
    $("masks").addEventListener("click", () => state.track !== null && select(null));
    document.addEventListener("keydown", onKey);
    bindEdits();
    bindZoom();
    let pending = null;
    window.addEventListener("resize", () => {
      cancelAnimationFrame(pending);
      pending = requestAnimationFrame(() => {
        if (!state.seq) return;
        drawTimeline();
        drawMasks();
      });
    });
  }

  function onKey(e) {
    if (!state.seq || e.ctrlKey || e.metaKey || e.altKey) return;
    // Leave to the focused control what it does itself: typing, the slider's keys, ticking a box.
    const { tagName: tag, type } = e.target;
    if (tag === "SELECT" || tag === "TEXTAREA" || (tag === "INPUT" && type !== "range" && type !== "checkbox")) return;
    if (type === "range" && ["ArrowLeft", "ArrowRight", "Home", "End"].includes(e.key)) return;
    if ((type === "checkbox" || tag === "BUTTON") && (e.key === " " || e.key === "Enter")) return;
    const toggle = { m: "masks", i: "ids", f: "flow", o: "occlusion" }[e.key];
    if (toggle) {
      const box = $(`toggle-${toggle}`);
      box.checked = !box.checked;
      goTo(state.t);
    } else if (e.key === "ArrowRight" || e.key === "ArrowLeft") {
      stop();
      goTo(state.t + (e.key === "ArrowRight" ? 1 : -1) * (e.shiftKey ? 10 : 1));
    } else if (e.key === "Home") {
      stop();
      goTo(0);
    } else if (e.key === "End") {
      stop();
      goTo(state.seq.stems.length - 1);
    } else if (e.key === " ") {
      play();
    } else if (e.key === "n" || e.key === "p") {
      stepReview(e.key === "n" ? 1 : -1);
    } else if (e.key === "Escape") {
      select(null);
    } else if (EDIT_KEYS[e.key]) {
      EDIT_ACTIONS[EDIT_KEYS[e.key]]();
    } else if (e.key === "u") {
      undo();
    } else if (e.key === "c" && state.track !== null) {
      $("edit-class").focus();
    } else if (e.key === "+" || e.key === "=") {
      zoomAt(1.5);
    } else if (e.key === "-") {
      zoomAt(1 / 1.5);
    } else if (e.key === "0") {
      zoomAt(1 / state.zoom.s);
    } else {
      return;
    }
    e.preventDefault();
  }

  /* ---------- edits ----------
   *
   * Pending edits are kept in the order made, as the EDITS.json list that `vis-annotate fix` applies
   * (vis_annotate/fix/edits.py). Each sequence shows a preview of its edits: owner[o][t] is the id
   * that holds base track o's mask in frame t after them (0: deleted). Ids are the dataset's, and a
   * split's new part gets the largest id in use + 1, written into the edit as new_track.
   */

  const OPS_TEXT = {
    merge: (e) => `merge ${e.track} into ${e.into}${e.from === undefined ? "" : ` from frame ${e.from}`}`,
    split: (e) => `split ${e.track} at frame ${e.frame} (new track ${e.new_track})`,
    swap: (e) => `swap ${e.track} and ${e.with} from frame ${e.from}`,
    set_class: (e) => `track ${e.track} is a ${categoryName(e.category)}`,
    delete_track: (e) => `delete track ${e.track}`,
    delete_detection: (e) => `delete track ${e.track}'s mask in frame ${e.frame}`,
    accept: (e) => `accept ${e.kind || "the entries"} of track ${e.track} at frame ${e.frame}`,
  };

  function categoryName(id) {
    const c = (state.dataset.categories || []).find((c) => c.id === id);
    return c ? c.name : `category ${id}`;
  }

  function ownerAt(seq, orig, t) {
    const owner = seq.preview.owner.get(orig);
    return owner ? owner[t] : 0;
  }

  function basePreview(seq) {
    const n = seq.stems.length;
    const owner = new Map();
    const info = new Map();
    for (const track of seq.tracks) {
      const a = new Int32Array(n);
      for (let t = 0; t < n; t++) if (track.state[t]) a[t] = track.id;
      owner.set(track.id, a);
      info.set(track.id, { class: track.class, class_name: track.class_name });
    }
    return { owner, info, edited: new Set() };
  }

  function clonePreview(p) {
    const owner = new Map();
    for (const [k, a] of p.owner) owner.set(k, a.slice());
    return { owner, info: new Map(p.info), edited: new Set(p.edited) };
  }

  // As fix's message: runs of consecutive frames, "frames 0-4, 6-16".
  const frameText = (frames) =>
    (frames.length === 1 ? "frame " : "frames ") + toRuns(frames).map(([a, b]) => (a === b ? `${a}` : `${a}-${b}`)).join(", ");

  function framesOf(p, id) {
    const out = new Set();
    for (const a of p.owner.values()) for (let t = 0; t < a.length; t++) if (a[t] === id) out.add(t);
    return [...out].sort((x, y) => x - y);
  }

  function idsInUse(p) {
    const ids = new Set();
    for (const a of p.owner.values()) for (const v of a) if (v) ids.add(v);
    return ids;
  }

  /* Apply one edit to a preview; returns what is wrong (as `vis-annotate fix` would say), or null. */
  function applyEdit(seq, p, e) {
    const n = seq.stems.length;
    const ids = idsInUse(p);
    const need = (id) => (ids.has(id) ? null : `${seq.name} has no track ${id}`);
    const inRange = (t) => (t >= 0 && t < n ? null : `frame ${t} is out of range (0..${n - 1})`);
    const move = (from, to, pred) => {
      for (const a of p.owner.values()) for (let t = 0; t < n; t++) if (a[t] === from && pred(t)) a[t] = to;
    };
    let err;
    switch (e.op) {
      case "merge": {
        if ((err = need(e.track) || need(e.into))) return err;
        if (e.track === e.into) return `merges track ${e.track} into itself`;
        const moved = framesOf(p, e.track).filter((t) => e.from === undefined || t >= e.from);
        if (!moved.length) return `track ${e.track} has no frame from ${e.from} on`;
        const into = new Set(framesOf(p, e.into));
        const both = moved.filter((t) => into.has(t));
        if (both.length) return `tracks ${e.track} and ${e.into} overlap in time (both in ${frameText(both)}): split one first`;
        move(e.track, e.into, (t) => e.from === undefined || t >= e.from);
        p.edited.add(e.into);
        break;
      }
      case "split": {
        if ((err = need(e.track) || inRange(e.frame))) return err;
        const frames = framesOf(p, e.track);
        if (!frames.some((t) => t >= e.frame)) return `track ${e.track} has no frame from ${e.frame} on`;
        if (frames[0] >= e.frame) return `track ${e.track} starts at frame ${frames[0]}: nothing before the split`;
        if (ids.has(e.new_track)) return `new_track ${e.new_track} is an id in use`;
        move(e.track, e.new_track, (t) => t >= e.frame);
        p.info.set(e.new_track, { ...p.info.get(e.track) });
        p.edited.add(e.track).add(e.new_track);
        break;
      }
      case "swap": {
        if ((err = need(e.track) || need(e.with) || inRange(e.from))) return err;
        if (e.track === e.with) return `swaps track ${e.track} with itself`;
        const later = (id) => framesOf(p, id).some((t) => t >= e.from);
        if (!later(e.track) && !later(e.with)) return `neither track ${e.track} nor track ${e.with} has a frame from ${e.from} on`;
        for (const a of p.owner.values()) {
          for (let t = e.from; t < n; t++) {
            if (a[t] === e.track) a[t] = e.with;
            else if (a[t] === e.with) a[t] = e.track;
          }
        }
        p.edited.add(e.track).add(e.with);
        break;
      }
      case "set_class": {
        if ((err = need(e.track))) return err;
        const c = (state.dataset.categories || []).find((c) => c.id === e.category);
        if (!c) return `category ${e.category} is not among the run's classes`;
        p.info.set(e.track, { class: c.class, class_name: c.class_name });
        p.edited.add(e.track);
        break;
      }
      case "delete_track":
        if ((err = need(e.track))) return err;
        move(e.track, 0, () => true);
        break;
      case "delete_detection":
        if ((err = need(e.track) || inRange(e.frame))) return err;
        if (!framesOf(p, e.track).includes(e.frame)) return `track ${e.track} has no mask in frame ${e.frame}`;
        move(e.track, 0, (t) => t === e.frame);
        p.edited.add(e.track);
        break;
      case "accept":
        if (!(seq.review || []).some((r) => r.track === e.track && r.frame === e.frame && (!e.kind || r.kind === e.kind))) {
          return `no review entry of track ${e.track} at frame ${e.frame}`;
        }
        break;
      default:
        return `unknown op ${e.op}`;
    }
    return null;
  }

  const colorOf = (seq, id) => {
    const base = seq.baseById.get(id);
    if (base) return base.color;
    // As render.track_color: golden-ratio hue steps.
    const h = (id * 0.618033988749895) % 1;
    const sat = id % 2 ? 0.85 : 0.6;
    const v = 0.95;
    const i = Math.floor(h * 6);
    const f = h * 6 - i;
    const [pp, q, tt] = [v * (1 - sat), v * (1 - sat * f), v * (1 - sat * (1 - f))];
    const rgb = [[v, tt, pp], [q, v, pp], [pp, v, tt], [pp, q, v], [tt, pp, v], [v, pp, q]][i % 6];
    return "#" + rgb.map((x) => Math.round(x * 255).toString(16).padStart(2, "0")).join("");
  };

  /* The tracks as the pending edits leave them: seq.view (by id) and seq.trackById. */
  function rebuildPreview(seq) {
    const p = basePreview(seq);
    for (const e of state.edits) if (e.sequence === seq.name) applyEdit(seq, p, e);
    seq.preview = p;
    const n = seq.stems.length;
    const byId = new Map();
    for (const [orig, a] of p.owner) {
      const base = seq.baseById.get(orig);
      for (let t = 0; t < n; t++) {
        if (!a[t]) continue;
        let track = byId.get(a[t]);
        if (!track) {
          const info = p.info.get(a[t]) || { class: base.class, class_name: base.class_name };
          track = { id: a[t], ...info, color: colorOf(seq, a[t]), state: new Uint8Array(n), flagged: new Set(), edited: p.edited.has(a[t]) };
          byId.set(a[t], track);
        }
        track.state[t] = base.state[t];
      }
    }
    for (const entry of seq.review || []) {
      const id = seq.baseById.has(entry.track) ? ownerAt(seq, entry.track, entry.frame) : 0;
      if (id && byId.has(id)) byId.get(id).flagged.add(entry.frame);
    }
    for (const track of byId.values()) {
      const frames = [];
      const interp = [];
      for (let t = 0; t < n; t++) {
        if (track.state[t] === MATCHED) frames.push(t);
        else if (track.state[t] === INTERPOLATED) interp.push(t);
      }
      track.matched = toRuns(frames);
      track.interpolated = seq.interpolation_known ? toRuns(interp) : [];
      const all = [...frames, ...interp].sort((x, y) => x - y);
      track.first = all[0];
      track.last = all[all.length - 1];
      track.length = all.length;
      track.flagged = [...track.flagged].sort((x, y) => x - y);
      if (!seq.interpolation_known) track.interpolated = null;
    }
    seq.view = [...byId.values()].sort((a, b) => a.id - b.id);
    seq.trackById = byId;
  }

  function toRuns(frames) {
    const out = [];
    for (const t of frames) {
      if (out.length && t === out[out.length - 1][1] + 1) out[out.length - 1][1] = t;
      else out.push([t, t]);
    }
    return out;
  }

  function currentEntry() {
    return (state.seq.review || []).find((e) => e.index === state.reviewIndex) || null;
  }

  /* Add an edit of the shown sequence (checked against the preview first). */
  function addEdit(fields) {
    const seq = state.seq;
    const edit = { op: fields.op, sequence: seq.name, ...fields };
    const entry = currentEntry();
    if (entry && fields.op !== "accept" && seq.baseById.has(entry.track) && ownerAt(seq, entry.track, entry.frame) === fields.track) {
      edit.entry = { kind: entry.kind, track: entry.track, frame: entry.frame };
    }
    const trial = clonePreview(seq.preview);
    const err = applyEdit(seq, trial, edit);
    showEditError(err);
    if (err) return false;
    state.edits.push(edit);
    afterEdits(edit.op === "split" ? edit.new_track : edit.op === "merge" ? edit.into : state.track);
    return true;
  }

  function afterEdits(keep) {
    const seq = state.seq;
    rebuildPreview(seq);
    state.track = keep !== null && seq.trackById.has(keep) ? keep : null;
    renderTimeline();
    drawReviewList();
    renderEdits();
    goTo(state.t);
  }

  /* Undo one edit, and the later edits of its sequence that no longer apply without it (a merge of
     the track a split made): left pending, `vis-annotate fix` would refuse the whole file. */
  function undo(index = state.edits.length - 1) {
    if (index < 0) return;
    const [removed] = state.edits.splice(index, 1);
    const dropped = [];
    for (const seq of Object.values(state.loaded)) {
      if (seq.name !== removed.sequence) continue;
      const p = basePreview(seq);
      state.edits = state.edits.filter((e) => {
        if (e.sequence !== seq.name || applyEdit(seq, p, e) === null) return true;
        dropped.push(e);
        return false;
      });
      rebuildPreview(seq);
    }
    showEditError(dropped.length ? dropped.map((e) => OPS_TEXT[e.op](e)).join("; ") : null, "undone with it, as it needed that edit");
    afterEdits(state.track);
  }

  function showEditError(text, why = "not added") {
    const box = $("edit-error");
    box.hidden = !text;
    box.textContent = text ? `${why}: ${text}` : "";
  }

  function renderEdits() {
    $("pending-count").textContent = state.edits.length;
    $("pending-list").replaceChildren(
      ...state.edits.map((e, i) =>
        el("li", { class: "pending-item", "data-op": e.op, "data-index": i },
          el("span", { class: "seq", text: e.sequence }), el("span", { class: "what", text: OPS_TEXT[e.op](e) }),
          el("button", { class: "undo-one", title: "undo this edit", text: "×", onclick: () => undo(i) })),
      ),
    );
    const none = !state.edits.length;
    for (const id of ["btn-undo", "btn-export", "btn-save"]) $(id).disabled = none;
    $("edit-status").textContent = none ? "no pending edit" : "";
    updateEditTools();
  }

  function updateEditTools() {
    if (!state.seq) return;
    const track = state.track === null ? null : state.seq.trackById.get(state.track);
    const entry = currentEntry();
    $("edit-subject").textContent = track
      ? `track ${track.id} · frame ${state.t}`
      : entry ? `review entry: track ${entry.track} · frame ${entry.frame}` : "select a track or a review entry";
    for (const id of ["btn-split", "btn-delete-detection", "btn-delete-track", "btn-merge", "btn-swap", "edit-class", "edit-target"]) {
      $(id).disabled = !track;
    }
    $("btn-accept").disabled = !entry;
    const target = $("edit-target");
    const keep = target.value;
    const others = track ? state.seq.view.filter((t) => t.id !== track.id) : [];
    target.replaceChildren(
      el("option", { value: "", text: "other track…" }),
      ...others.map((t) => el("option", { value: t.id, text: `${t.id} ${t.class_name} (${t.first}–${t.last})` })),
    );
    if (others.some((t) => String(t.id) === keep)) target.value = keep;
    const cls = $("edit-class");
    cls.replaceChildren(
      el("option", { value: "", text: "class…" }),
      ...(state.dataset.categories || []).map((c) => el("option", { value: c.id, text: c.name })),
    );
  }

  function target() {
    const v = $("edit-target").value;
    if (v === "") {
      showEditError("choose the other track under “with” first");
      return null;
    }
    return +v;
  }

  const EDIT_ACTIONS = {
    split: () => state.track !== null && addEdit({ op: "split", track: state.track, frame: state.t, new_track: Math.max(0, ...idsInUse(state.seq.preview)) + 1 }),
    delete_detection: () => state.track !== null && addEdit({ op: "delete_detection", track: state.track, frame: state.t }),
    delete_track: () => state.track !== null && addEdit({ op: "delete_track", track: state.track }),
    merge: () => {
      const into = state.track !== null && target();
      if (!into) return;
      const edit = { op: "merge", track: state.track, into };
      if ($("edit-from-here").checked) edit.from = state.t;
      addEdit(edit);
    },
    swap: () => {
      const other = state.track !== null && target();
      if (other) addEdit({ op: "swap", track: state.track, with: other, from: state.t });
    },
    accept: () => {
      const entry = currentEntry();
      if (entry) addEdit({ op: "accept", track: entry.track, frame: entry.frame, kind: entry.kind });
    },
  };

  /* The EDITS.json document of the pending edits, with each edited sequence's tracks digest. */
  function editsDocument() {
    const base = {};
    for (const e of state.edits) {
      const seq = state.loaded[e.sequence];
      if (seq && seq.digest) base[e.sequence] = seq.digest;
    }
    const edits = state.edits.map((e) => ({ ...e }));
    return { format: "vis-annotate-edits", version: 1, base, edits };
  }

  function exportEdits() {
    const text = JSON.stringify(editsDocument(), null, 1) + "\n";
    const url = URL.createObjectURL(new Blob([text], { type: "application/json" }));
    const a = el("a", { href: url, download: "EDITS.json" });
    document.body.append(a);
    a.click();
    a.remove();
    setTimeout(() => URL.revokeObjectURL(url), 1000);
    $("edit-status").textContent = `downloaded EDITS.json: vis-annotate fix ${state.dataset.path} --edits EDITS.json`;
  }

  async function saveEdits() {
    const status = $("edit-status");
    try {
      const response = await fetch("/api/edits", {
        method: "POST",
        headers: { "Content-Type": "application/json" },
        body: JSON.stringify(editsDocument(), null, 1) + "\n",
      });
      const answer = await response.json();
      if (!response.ok) throw new Error(answer.error || response.statusText);
      status.textContent = `saved ${answer.saved}: vis-annotate fix ${state.dataset.path} --edits ${answer.path}`;
      status.dataset.saved = answer.path;
    } catch (err) {
      status.textContent = `not saved: ${err.message || err}`;
    }
  }

  function bindEdits() {
    $("btn-split").onclick = EDIT_ACTIONS.split;
    $("btn-delete-detection").onclick = EDIT_ACTIONS.delete_detection;
    $("btn-delete-track").onclick = EDIT_ACTIONS.delete_track;
    $("btn-merge").onclick = EDIT_ACTIONS.merge;
    $("btn-swap").onclick = EDIT_ACTIONS.swap;
    $("btn-accept").onclick = EDIT_ACTIONS.accept;
    $("edit-class").onchange = (e) => {
      if (e.target.value !== "" && state.track !== null) addEdit({ op: "set_class", track: state.track, category: +e.target.value });
    };
    $("btn-undo").onclick = () => undo();
    $("btn-export").onclick = exportEdits;
    $("btn-save").onclick = saveEdits;
    $("btn-save").hidden = !location.protocol.startsWith("http");
    for (const b of document.querySelectorAll("#edit-panel button")) b.addEventListener("mousedown", (e) => e.preventDefault());
    window.addEventListener("beforeunload", (e) => {
      if (state.edits.length) e.preventDefault();
    });
    renderEdits();
  }

  /* ---------- zoom on the frame ---------- */

  function applyZoom() {
    const z = state.zoom;
    const stage = $("stage");
    const w = stage.clientWidth;
    const h = stage.clientHeight;
    z.x = Math.min(0, Math.max(w - w * z.s, z.x));
    z.y = Math.min(0, Math.max(h - h * z.s, z.y));
    $("zoom").style.transform = `translate(${z.x}px, ${z.y}px) scale(${z.s})`;
    stage.classList.toggle("zoomed", z.s > 1);
    $("zoom-level").textContent = `${Math.round(z.s * 100)}%`;
  }

  function zoomAt(factor, cx, cy) {
    const z = state.zoom;
    const s = Math.min(8, Math.max(1, z.s * factor));
    const stage = $("stage");
    if (cx === undefined) [cx, cy] = [stage.clientWidth / 2, stage.clientHeight / 2];
    z.x = cx - ((cx - z.x) * s) / z.s;
    z.y = cy - ((cy - z.y) * s) / z.s;
    z.s = s;
    applyZoom();
    if (state.seq) drawMasks();
  }

  function bindZoom() {
    const stage = $("stage");
    stage.addEventListener(
      "wheel",
      (e) => {
        e.preventDefault();
        const r = stage.getBoundingClientRect();
        zoomAt(Math.exp(-e.deltaY * 0.0015), e.clientX - r.left, e.clientY - r.top);
      },
      { passive: false },
    );
    let drag = null;
    stage.addEventListener("mousedown", (e) => {
      if (state.zoom.s > 1 && e.button === 0) drag = { x: e.clientX, y: e.clientY, moved: false };
    });
    window.addEventListener("mousemove", (e) => {
      if (!drag) return;
      const dx = e.clientX - drag.x;
      const dy = e.clientY - drag.y;
      if (Math.abs(dx) + Math.abs(dy) > 3) drag.moved = true;
      if (!drag.moved) return;
      state.zoom.x += dx;
      state.zoom.y += dy;
      drag.x = e.clientX;
      drag.y = e.clientY;
      applyZoom();
    });
    window.addEventListener("mouseup", () => {
      if (drag && drag.moved) {
        // The click that ends a drag selects nothing.
        stage.addEventListener("click", (e) => e.stopPropagation(), { capture: true, once: true });
      }
      drag = null;
    });
    $("btn-zoom-in").onclick = () => zoomAt(1.5);
    $("btn-zoom-out").onclick = () => zoomAt(1 / 1.5);
    $("btn-zoom-reset").onclick = () => zoomAt(1 / state.zoom.s);
    applyZoom();
  }

  return { dataset, sequence, missing, editsDocument };
})();
