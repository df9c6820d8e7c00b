"use strict";
// The review page. Everything taken from the data is put into the page as text (textContent,
// attribute values), never parsed as HTML. Shots are paged, and pictures load lazily. The page
// holds what filters, counts and histograms need over every shot; the cards' data is in files
// beside it (shots/page-NNNN.js, rows_per_file rows each), loaded as script elements (file://
// pages may not fetch) when a card of theirs is shown.
(() => {
  const data = JSON.parse(document.getElementById("wsvd-data").textContent);
  const nonce = document.currentScript.nonce;
  let overrides = JSON.parse(document.getElementById("wsvd-overrides").textContent);
  const token = document.querySelector('meta[name="wsvd-token"]').content;
  const served = token !== "" && location.protocol.startsWith("http");
  const PAGE_SIZE = 50;
  const LABELS = {
    middle_mean_luma: "mean luma (middle frame)", text_coverage: "text coverage",
    vertical_fraction: "vertical disparity fraction", disparity_range: "disparity range (px)",
    lr_fraction: "left-right consistent fraction", origin_score: "origin score (converted)",
  };
  const specs = Object.fromEntries(data.metrics.map((m) => [m.key, m]));
  let page = 0;

  function el(tag, attrs, ...children) {
    const node = document.createElement(tag);
    for (const [key, value] of Object.entries(attrs || {})) {
      if (key === "class") node.className = value;
      else if (key === "text") node.textContent = value;
      else node.setAttribute(key, value);
    }
    for (const child of children) if (child !== null && child !== undefined) node.append(child);
    return node;
  }
  const fmt = (v) => (v === null || v === undefined ? "–" : Math.abs(v) >= 100 ? v.toFixed(1)
    : Math.abs(v) >= 1 ? v.toFixed(2) : v.toFixed(3));
  const pad = (n) => String(n).padStart(4, "0");
  const thumb = (video, index, kind) => `thumbs/${video}/shot_${pad(index)}.${kind}`;
  const key = (video, shot) => `${video}/${shot === null || shot === undefined ? "" : shot}`;
  const overrideOf = (video, shot) => overrides.find((e) => key(e.video, e.shot) === key(video, shot));
  const failing = (spec, value, threshold) => spec.rejects === "below" ? value < threshold : value > threshold;
  const name = (path) => path.split("/").pop();

  // ------------------------------------------------------------------ rows and filters
  // A video of the summary: [id, path, status, format, reason codes, shots]; a row: a shot (its
  // index, and its kind: [status, reason codes]), or a video without shots (index null).
  const videos = data.videos.map(([id, path, status, format, reasons, shots], n) => ({ n, id, path, status, format, codes: reasons, shots }));
  const rows = [];
  for (const video of videos) {
    for (let n = 0; n < Math.max(1, video.shots); n += 1) {
      const at = rows.length;
      const [status, reasons] = data.kinds[data.kind[at]];
      rows.push({ at, video, shot: data.shots[at] === null ? null : { i: data.shots[at], s: status, codes: reasons } });
    }
  }
  const codes = (row) => [...row.video.codes, ...(row.shot ? row.shot.codes : [])];
  const shotStatus = (row) => (row.shot ? row.shot.s : "");
  const groupOf = {
    video: () => "",
    status: (row) => row.shot ? `shot ${row.shot.s}` : `video ${row.video.status}`,
    reason: (row) => codes(row)[0] || (row.shot ? row.shot.s : row.video.status),
    format: (row) => row.video.format || "unknown",
  };
  const hasHand = (row) => overrides.some((e) => e.video === row.video.id && (e.shot === null || (row.shot && e.shot === row.shot.i)));

  function fillSelect(id, values) {
    const select = document.getElementById(id);
    for (const value of [...new Set(values)].sort()) select.append(el("option", { value, text: value }));
  }
  fillSelect("f-status", videos.map((v) => v.status));
  fillSelect("f-shot", data.kinds.map(([status]) => status).filter(Boolean));
  fillSelect("f-reason", [...videos.flatMap((v) => v.codes), ...data.kinds.flatMap(([, reasons]) => reasons)]);
  fillSelect("f-format", videos.map((v) => v.format || "unknown"));

  // ------------------------------------------------------------------ the files of cards' data
  const files = new Map();  // number -> { videos: {n: the video's card data}, shots: [...] }
  const loading = new Map();  // number -> a promise of the file
  const fileOf = (row) => Math.floor(row.at / data.rows_per_file);
  window.wsvdShots = (part) => { if (part.stamp === data.stamp) files.set(part.file, part); };
  function load(number) {
    if (!loading.has(number)) {
      loading.set(number, new Promise((resolve, reject) => {
        const script = el("script", { src: `shots/page-${pad(number)}.js` });
        script.nonce = nonce;
        script.addEventListener("load", () => {
          script.remove();
          if (files.has(number)) resolve();
          else reject(new Error(`${script.src} is from another build of this page: reload it`));
        });
        script.addEventListener("error", () => {
          script.remove();
          reject(new Error(`cannot read ${script.src}: run \`wsvdcurate review\` again to write it`));
        });
        document.body.append(script);
      }).catch((error) => { loading.delete(number); throw error; }));
    }
    return loading.get(number);
  }
  // A row's video and shot as its cards show them (its file loaded).
  function cardData(row) {
    const part = files.get(fileOf(row));
    const video = Object.assign({}, row.video, part.videos[row.video.n]);
    return { video, shot: part.shots[row.at - fileOf(row) * data.rows_per_file] };
  }

  function filtered() {
    const value = (id) => document.getElementById(id).value;
    const [status, shot, reason, format, hand] = ["f-status", "f-shot", "f-reason", "f-format", "f-hand"].map(value);
    const text = value("f-text").trim().toLowerCase();
    const kept = rows.filter((row) => (!status || row.video.status === status)
      && (!shot || shotStatus(row) === shot) && (!reason || codes(row).includes(reason))
      && (!format || (row.video.format || "unknown") === format)
      && (!hand || (hand === "yes") === hasHand(row))
      && (!text || row.video.path.toLowerCase().includes(text) || row.video.id.startsWith(text)));
    const group = groupOf[value("f-group")];
    if (value("f-group") !== "video") {
      const order = new Map(kept.map((row, i) => [row, i]));
      kept.sort((a, b) => group(a).localeCompare(group(b)) || order.get(a) - order.get(b));
    }
    return { kept, group };
  }

  // ------------------------------------------------------------------ clicks (served only)
  async function post(video, shot, verdict, note) {
    const message = document.getElementById("message");
    try {
      const response = await fetch("/api/overrides", {
        method: "POST", headers: { "Content-Type": "application/json", "X-WSVD-Token": token },
        body: JSON.stringify({ video, shot, verdict, note }),
      });
      const body = await response.json();
      if (!response.ok) throw new Error(body.error || response.statusText);
      overrides = body.overrides;
      message.className = "";
      message.textContent = `saved: ${name(videos.find((v) => v.id === video).path)}`
        + `${shot === null ? "" : ` shot ${shot}`} ${verdict || "cleared"}; rerun into this folder to apply it`;
      render();
    } catch (error) {
      message.className = "error";
      message.textContent = `not saved: ${error.message}`;
    }
  }

  function controls(video, shot, verdicts) {
    if (!served) return null;
    const current = overrideOf(video.id, shot);
    const note = el("input", { type: "text", placeholder: "note", "aria-label": "note" });
    note.value = current ? current.note : "";
    const box = el("div", { class: "controls" });
    for (const [verdict, label] of verdicts) {
      const button = el("button", { type: "button", "data-verdict": verdict || "clear", text: label });
      button.addEventListener("click", () => post(video.id, shot, verdict, note.value));
      box.append(button);
    }
    box.append(note);
    return box;
  }

  // ------------------------------------------------------------------ cards
  function handBadge(video, shot, applied) {
    const entry = overrideOf(video.id, shot);
    if (!entry && !applied) return null;
    if (!entry) return el("span", { class: "badge pending", text: `by hand: ${applied} cleared (rerun to apply)` });
    const pending = entry.verdict !== applied;
    const text = `by hand: ${entry.verdict}${entry.note ? ` – ${entry.note}` : ""}${pending ? " (rerun to apply)" : ""}`;
    return el("span", { class: `badge hand${pending ? " pending" : ""}`, "data-override": entry.verdict, text });
  }

  function videoCard(video) {
    const head = el("h2", {}, el("span", { text: video.path }),
      el("span", { class: `badge ${video.status}`, text: video.status }),
      el("span", { class: "badge", text: video.format || "unknown format" }),
      video.right_first ? el("span", { class: "badge", text: "right view stored first" }) : null,
      handBadge(video, null, video.o));
    const card = el("section", { class: "video", "data-video": video.id }, head,
      el("div", { text: `id ${video.id} · ${video.shots} shots` }));
    if (video.source) {
      const link = /^https?:\/\//.test(video.source_url || "")
        ? el("a", { href: video.source_url, rel: "noopener noreferrer", text: video.source_url }) : null;
      card.append(el("div", { class: "source" }, el("span", { text: "source: " }), link,
        el("span", { text: link ? video.source.slice(video.source_url.length) : video.source })));
    }
    if (video.error) card.append(el("div", { text: `error: ${video.error}` }));
    if (video.reasons.length) card.append(reasonList(video.reasons));
    card.append(...[controls(video, null, [["swap_eyes", "eyes swapped"], ["not_stereo", "not stereo"], [null, "clear"]])].filter(Boolean));
    return card;
  }

  const reasonList = (reasons) => el("ul", { class: "reasons" },
    ...reasons.map((r) => el("li", { text: `${r[0]} (${r[1]}): ${r[4]}` })));

  function picture(src, caption, alt) {
    const img = el("img", { src, alt, loading: "lazy", width: "240", height: "135" });
    img.addEventListener("load", () => img.removeAttribute("height"), { once: true });
    return el("figure", {}, img, el("figcaption", { text: caption }));
  }

  function disparityPicture(video, shot) {
    if (!shot.p.includes("d")) {
      return el("figure", {}, el("div", { class: "none", text: "no disparity: rejected before the stereo checks" }),
        el("figcaption", { text: "disparity" }));
    }
    const figure = picture(thumb(video.id, shot.i, "disparity.jpg"), "disparity (px, left − right)", "disparity");
    const scale = el("div", { class: "scale" });
    scale.style.background = `linear-gradient(to right, ${data.colormap.join(", ")})`;
    figure.append(scale, el("div", { class: "scale-labels" }, el("span", { text: fmt(shot.lo) }),
      el("span", { text: fmt((shot.lo + shot.hi) / 2) }), el("span", { text: `${fmt(shot.hi)} px` })));
    return figure;
  }

  function metricTable(video, shot) {
    const table = el("table", { class: "metrics" },
      el("tr", {}, el("th", { text: "metric" }), el("th", { text: "value" }), el("th", { text: "threshold" })));
    for (const [metric, value] of Object.entries(shot.m)) {
      const threshold = video.thresholds[metric];
      const spec = specs[metric];
      const fails = spec && threshold !== undefined && failing(spec, value, threshold);
      const limit = spec && threshold !== undefined ? `${spec.rejects === "below" ? "≥" : "≤"} ${fmt(threshold)}` : "";
      table.append(el("tr", {}, el("td", { text: LABELS[metric] || metric }),
        el("td", { class: fails ? "fail" : "", text: fmt(value) }), el("td", { text: limit })));
    }
    return table;
  }

  function shotCard(video, shot) {
    const middle = Math.floor((shot.a + shot.b - 1) / 2);
    const head = el("h3", {}, el("span", { text: `shot ${shot.i} · frames ${shot.a}–${shot.b - 1}` }),
      el("span", { class: `badge ${shot.s}`, "data-status": shot.s, text: shot.s }),
      shot.s === "accepted" ? el("span", { class: "badge", text: `${shot.k} frames kept` }) : null,
      handBadge(video, shot.i, shot.o));
    const pics = el("div", { class: "pics" });
    pics.append(shot.p.includes("l") ? picture(thumb(video.id, shot.i, "left.jpg"), `left view, frame ${middle}`, "left view")
      : el("figure", {}, el("div", { class: "none", text: "no picture (run `wsvdcurate review` with the video in place)" })));
    pics.append(disparityPicture(video, shot));
    if (shot.p.includes("v")) pics.append(picture(thumb(video.id, shot.i, "valid.png"), "valid (the EXR's mask)", "valid mask"));
    const card = el("article", { class: "card", "data-video": video.id, "data-shot": String(shot.i) }, head, pics,
      metricTable(video, shot));
    if (shot.r.length) card.append(reasonList(shot.r));
    if (shot.p.includes("s")) card.append(el("img", { class: "strip", src: thumb(video.id, shot.i, "strip.jpg"), alt: "kept frames", loading: "lazy" }));
    if (shot.p.includes("o")) card.append(el("img", { class: "strip", src: thumb(video.id, shot.i, "origin.jpg"), alt: "origin evidence: left and right views around the band only the right eye sees (outlined)", title: "judged converted: the band only the right eye sees, left and right views side by side", loading: "lazy" }));
    card.append(...[controls(video, shot.i, [["accept", "accept"], ["reject", "reject"], [null, "clear"]])].filter(Boolean));
    return card;
  }

  // ------------------------------------------------------------------ the list, paged
  function pager(id, pages, total) {
    const nav = document.getElementById(id);
    nav.replaceChildren();
    const go = (to) => { page = Math.max(0, Math.min(pages - 1, to)); render(); window.scrollTo(0, 0); };
    const prev = el("button", { type: "button", text: "← previous" });
    const next = el("button", { type: "button", text: "next →" });
    prev.disabled = page === 0;
    next.disabled = page >= pages - 1;
    prev.addEventListener("click", () => go(page - 1));
    next.addEventListener("click", () => go(page + 1));
    nav.append(prev, el("span", { text: `page ${page + 1} of ${pages} · ${total} rows` }), next);
  }

  let renders = 0;
  function render() {
    const { kept, group } = filtered();
    const pages = Math.max(1, Math.ceil(kept.length / PAGE_SIZE));
    page = Math.min(page, pages - 1);
    pager("pager-top", pages, kept.length);
    pager("pager-bottom", pages, kept.length);
    const shown = kept.slice(page * PAGE_SIZE, (page + 1) * PAGE_SIZE);
    const list = document.getElementById("list");
    const ticket = ++renders;
    const missing = [...new Set(shown.map(fileOf))].filter((number) => !files.has(number));
    if (missing.length) {  // drawn again once loaded, unless another render came first
      list.setAttribute("aria-busy", "true");
      Promise.all(missing.map(load)).then(() => { if (ticket === renders) render(); }, (error) => {
        const message = document.getElementById("message");
        message.className = "error";
        message.textContent = error.message;
      });
      return;
    }
    list.removeAttribute("aria-busy");
    const items = [];
    let lastGroup = null;
    let lastVideo = null;
    for (const row of shown) {
      const { video, shot } = cardData(row);
      const heading = group(row);
      if (heading !== lastGroup && heading) items.push(el("h2", { class: "group", text: heading }));
      if (heading !== lastGroup || row.video !== lastVideo) items.push(videoCard(video));
      if (shot) items.push(shotCard(video, shot));
      lastGroup = heading;
      lastVideo = row.video;
    }
    list.replaceChildren(...items);
  }

  // ------------------------------------------------------------------ histograms
  const SVG = "http://www.w3.org/2000/svg";
  function svg(tag, attrs) {
    const node = document.createElementNS(SVG, tag);
    for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, v);
    return node;
  }

  // Counted over every shot when the page was made (paging.py): its bins, and at each step of
  // the slider the shots that pass, those a move there would win (rejected for this metric
  // alone, passing there) and lose (accepted, not by hand, failing there).
  function histogram(spec) {
    const counted = spec.histogram;
    if (!counted) return null;
    const { lo, hi } = counted;
    const BINS = counted.bins.length, W = 320, H = 90;
    const counts = counted.bins;
    const top = Math.max(...counts);
    const chart = svg("svg", { width: W, height: H + 14, viewBox: `0 0 ${W} ${H + 14}`, role: "img" });
    const bars = counts.map((c, i) => {
      const h = c ? Math.max(1, (c / top) * H) : 0;
      const bar = svg("rect", { x: (i * W) / BINS, y: H - h, width: W / BINS - 1, height: h });
      chart.append(bar);
      return bar;
    });
    const line = svg("line", { y1: 0, y2: H, stroke: "#c00", "stroke-width": 2 });
    chart.append(line);
    const lowLabel = svg("text", { x: 0, y: H + 12, "font-size": 10 });
    lowLabel.textContent = fmt(lo);
    const highLabel = svg("text", { x: W, y: H + 12, "font-size": 10, "text-anchor": "end" });
    highLabel.textContent = fmt(hi);
    chart.append(lowLabel, highLabel);
    const slider = el("input", { type: "range", min: counted.min, max: counted.max, step: counted.step, "aria-label": `${spec.key} threshold` });
    slider.value = spec.threshold;
    const text = el("p", { "data-metric": spec.key });
    const update = () => {
      const step = Math.max(0, Math.min(counted.pass.length - 1, Math.round((Number(slider.value) - counted.min) / counted.step)));
      const t = step === counted.at ? spec.threshold : counted.min + step * counted.step;
      line.setAttribute("x1", ((t - lo) / (hi - lo)) * W);
      line.setAttribute("x2", ((t - lo) / (hi - lo)) * W);
      bars.forEach((bar, i) => bar.setAttribute("fill", failing(spec, lo + ((i + 0.5) * (hi - lo)) / BINS, t) ? "#e99" : "#7b7"));
      const [pass, won, lost] = [counted.pass[step], counted.won[step], counted.lost[step]];
      text.textContent = `threshold ${fmt(t)} (run with ${fmt(spec.threshold)}; rejects ${spec.rejects} it): `
        + `${pass} of ${counted.shots} shots pass; moving it here wins ${won} shot(s) rejected for ${spec.code} alone, loses ${lost} accepted`;
    };
    slider.addEventListener("input", update);
    update();
    return el("div", { class: "histogram" }, el("h3", { text: LABELS[spec.key] || spec.key }), chart, slider, text);
  }

  // ------------------------------------------------------------------ start
  function summary() {
    const shots = rows.filter((r) => r.shot);
    const accepted = shots.filter((r) => r.shot.s === "accepted").length;
    return `${videos.length} videos, ${shots.length} shots (${accepted} accepted), `
      + `${overrides.length} verdicts by hand · made ${data.generated}`
      + (served ? "" : " · static copy: run `wsvdcurate review OUT --serve` to give verdicts");
  }
  document.getElementById("title").textContent = `wsvdcurate review: ${data.title}`;
  document.title = `review: ${data.title}`;
  document.getElementById("summary").textContent = summary();
  const histograms = document.getElementById("histograms");
  for (const spec of data.metrics) { const h = histogram(spec); if (h) histograms.append(h); }
  document.getElementById("filters").addEventListener("input", () => { page = 0; render(); });
  document.getElementById("filters").addEventListener("submit", (event) => event.preventDefault());
  render();
})();
