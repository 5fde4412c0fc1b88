/* plantbake report page: builds the totals, the failure table, the sortable / filterable asset
   table and one card per asset from window.PLANTBAKE_REPORT (report-index.js). Vanilla JS,
   no network: the page works opened from a file share. Text goes in through textContent only. */
(function () {
  "use strict";
  var R = window.PLANTBAKE_REPORT;
  if (!R) { throw new Error("report-index.js did not load"); }
  // card bodies are filled when a card comes within 1200 px of the viewport (see card())
  var filler = "IntersectionObserver" in window ? new IntersectionObserver(function (entries) {
    entries.forEach(function (e) { if (e.isIntersecting) { fill(e.target); } });
  }, {rootMargin: "1200px 0px"}) : null;
  var byName = {};

  function el(tag, attrs, text) {
    var e = document.createElement(tag);
    if (attrs) { Object.keys(attrs).forEach(function (k) { e.setAttribute(k, attrs[k]); }); }
    if (text !== undefined && text !== null) { e.textContent = String(text); }
    return e;
  }
  function fmt(v, digits) {
    if (v === null || v === undefined || (typeof v === "number" && !isFinite(v))) { return "\u2013"; }
    if (typeof v !== "number") { return String(v); }
    if (digits !== undefined) { return v.toFixed(digits); }
    return Math.abs(v) >= 1000 ? Math.round(v).toLocaleString("en-US") : String(Math.round(v * 1000) / 1000);
  }

  // ---- totals
  var T = R.totals, totals = document.getElementById("totals");
  [["assets", T.assets], ["failed", T.failed], ["pending", T.pending],
   ["triangles in", fmt(T.triangles_in)], ["triangles out", fmt(T.triangles_out)],
   ["billboards", fmt(T.billboards)], ["texture MB", fmt(T.texture_mb, 1)],
   ["on disk MB", fmt(T.disk_mb, 1)], ["bake hours", fmt(T.bake_seconds === null ? null : T.bake_seconds / 3600, 2)],
   ["max peak MB", fmt(T.peak_rss_mb_max, 0)], ["worst error", fmt(T.error_max, 3)],
   ["mean error", fmt(T.error_mean, 3)], ["with warnings", T.with_warnings]
  ].forEach(function (kv) {
    var d = el("div", {"data-total": kv[0]});
    d.appendChild(el("dt", null, kv[0])); d.appendChild(el("dd", null, kv[1]));
    totals.appendChild(d);
  });

  // ---- failed inputs
  var ftb = document.querySelector("#failed tbody");
  if (!R.failed.length) {
    var tr0 = el("tr"); tr0.appendChild(el("td", {colspan: 3, "class": "none"}, "no failed inputs"));
    ftb.appendChild(tr0);
  }
  R.failed.forEach(function (f) {
    var tr = el("tr", {"class": "failed-row", "data-name": f.name});
    tr.appendChild(el("td", null, f.name));
    tr.appendChild(el("td", null, f.input));
    tr.appendChild(el("td", {"class": "reason"}, f.error));
    ftb.appendChild(tr);
  });
  var pend = document.getElementById("pending");
  if (R.pending.length) {
    pend.textContent = R.pending.length + " input(s) still queued or running: " +
      R.pending.map(function (p) { return p.name + " (" + p.state + ")"; }).join(", ");
  }

  // ---- asset table
  var COLS = [
    {key: "name", label: "asset", num: false},
    {key: "error", label: "image error (FLIP)", num: true, digits: 4},
    {key: "error_source", label: "against", num: false},
    {key: "coverage", label: "coverage", num: true, digits: 3},
    {key: "triangles_in", label: "tris in", num: true},
    {key: "triangles_out", label: "tris out", num: true},
    {key: "billboards", label: "billboards", num: true},
    {key: "texture_mb", label: "texture MB", num: true, digits: 1},
    {key: "seconds_total", label: "bake s", num: true, digits: 1},
    {key: "peak_rss_mb", label: "peak MB", num: true, digits: 0},
    {key: "n_warnings", label: "warnings", num: true}
  ];
  var assets = R.assets;
  assets.forEach(function (a) {
    a.n_warnings = a.warnings.length;
    a.search = [a.name, a.input, a.warnings.join(" "), Object.keys(a.reasons).map(function (k) { return a.reasons[k]; }).join(" ")]
      .join(" ").toLowerCase();
  });
  var head = document.querySelector("#assets thead tr"), body = document.querySelector("#assets tbody");
  COLS.forEach(function (c) {
    var th = el("th", {"data-key": c.key, "class": c.num ? "num" : "", scope: "col"}, c.label);
    th.addEventListener("click", function () { sortBy(c.key); });
    head.appendChild(th);
  });
  var rows = {}, cards = {};
  assets.forEach(function (a) {
    var tr = el("tr", {"class": "asset-row", "data-name": a.name});
    COLS.forEach(function (c) {
      var td = el("td", {"class": c.num ? "num" : "", "data-key": c.key});
      if (c.key === "name") {
        var link = el("a", {href: "#card-" + a.name}, a.name); td.appendChild(link);
      } else { td.textContent = c.num ? fmt(a[c.key], c.digits) : (a[c.key] || "\u2013"); }
      if (a[c.key] !== null && a[c.key] !== undefined) { td.setAttribute("data-value", a[c.key]); }
      tr.appendChild(td);
    });
    rows[a.name] = tr;
    cards[a.name] = card(a);
  });

  var state = {key: "error", dir: -1};
  function cmp(x, y) {
    var a = x[state.key], b = y[state.key];
    var na = a === null || a === undefined, nb = b === null || b === undefined;
    if (na || nb) { return na && nb ? x.name.localeCompare(y.name) : (na ? 1 : -1); } // missing: last
    if (typeof a === "string") { return state.dir * a.localeCompare(b); }
    return a === b ? x.name.localeCompare(y.name) : state.dir * (a < b ? -1 : 1);
  }
  function sortBy(key) {
    state.dir = state.key === key ? -state.dir : (key === "name" || key === "error_source" ? 1 : -1);
    state.key = key;
    update();
  }
  var filter = document.getElementById("filter"), only = document.getElementById("only");
  filter.addEventListener("input", update);
  only.addEventListener("change", update);
  function visible(a) {
    var q = filter.value.trim().toLowerCase();
    if (q && q.split(/\s+/).some(function (w) { return a.search.indexOf(w) < 0; })) { return false; }
    if (only.value === "warnings") { return a.n_warnings > 0; }
    if (only.value === "reference") { return a.error_source === "reference"; }
    return true;
  }
  var cardBox = document.getElementById("cards"), shown = document.getElementById("shown");
  function update() {
    assets.sort(cmp);
    var n = 0;
    Array.prototype.forEach.call(head.children, function (th) {
      th.setAttribute("aria-sort", th.getAttribute("data-key") === state.key ?
        (state.dir < 0 ? "descending" : "ascending") : "none");
    });
    assets.forEach(function (a) {
      var v = visible(a);
      n += v ? 1 : 0;
      rows[a.name].hidden = !v; cards[a.name].hidden = !v;
      body.appendChild(rows[a.name]); cardBox.appendChild(cards[a.name]);
    });
    shown.textContent = n + " of " + assets.length + " assets";
  }

  // ---- one card per asset: a shell now (name, error, input), the body when it comes near the
  // viewport, so a page of hundreds of assets builds and lays out only what is seen
  function card(a) {
    var c = el("article", {"class": "card", id: "card-" + a.name, "data-name": a.name});
    var h = el("h3"); h.appendChild(el("span", null, a.name));
    h.appendChild(el("span", {"class": "err"}, "FLIP " + fmt(a.error, 4) + (a.error_source ? " vs " + a.error_source : "")));
    c.appendChild(h);
    c.appendChild(el("div", {"class": "input"}, a.input));
    byName[a.name] = a;
    if (filler) { filler.observe(c); } else { fill(c); }
    return c;
  }
  function fill(c) {
    if (c.getAttribute("data-filled")) { return; }
    c.setAttribute("data-filled", "1");
    if (filler) { filler.unobserve(c); }
    var a = byName[c.getAttribute("data-name")];
    var refs = a.reference_images || [];
    if (a.thumbs && a.thumbs.views.length) {
      // columns: one per view (distance, time); rows: original mesh, billboards, reference
      var V = a.thumbs.views;
      var grid = el("div", {"class": "views", style: "grid-template-columns: 70px repeat(" + V.length + ", minmax(0, " + a.thumbs.size + "px))"});
      grid.appendChild(el("span"));
      V.forEach(function (v) { grid.appendChild(el("span", {"class": "collabel"}, v.distance + " " + v.time)); });
      ["original", "billboards"].forEach(function (lod) {
        grid.appendChild(el("span", {"class": "rowlabel"}, lod === "original" ? "original mesh" : "billboards"));
        V.forEach(function (v) {
          var f = el("figure");
          f.appendChild(el("img", {loading: "lazy", src: a.thumbs.base + v[lod], width: a.thumbs.size,
            height: a.thumbs.size, alt: a.name + " " + lod + " " + v.distance + " " + v.time}));
          if (lod === "billboards") { f.appendChild(el("figcaption", null, "FLIP " + fmt(v.flip_plant, 3) + " \u00b7 cov \u00d7" + fmt(v.coverage_ratio, 2))); }
          grid.appendChild(f);
        });
      });
      c.appendChild(grid);
    } else {
      c.appendChild(el("p", {"class": "none"}, "no thumbnails"));
    }
    if (refs.length) {
      var rg = el("div", {"class": "views refs", style: "grid-template-columns: 70px repeat(" + refs.length + ", minmax(0, 192px))"});
      rg.appendChild(el("span", {"class": "rowlabel"}, "reference"));
      refs.forEach(function (src) {
        var f = el("figure"); f.appendChild(el("img", {loading: "lazy", src: src, alt: a.name + " reference"}));
        rg.appendChild(f);
      });
      c.appendChild(rg);
    }
    var dl = el("dl", {"class": "figs"});
    function fig(k, v) { dl.appendChild(el("dt", null, k)); dl.appendChild(el("dd", null, v)); }
    var ref = a.reference || {};
    if (ref.source) {
      fig("vs " + (ref.against || "reference"), "FLIP " + fmt(ref.flip, 4) +
          (ref.flip_floor !== undefined ? " (noise floor " + fmt(ref.flip_floor, 3) + ")" : "") + ", coverage " + fmt(ref.coverage, 3) +
          ", luminance " + fmt(ref.luminance, 3) + " (" + ref.source + ")");
    }
    if (a.lod) { fig("billboards vs mesh", "FLIP " + fmt(a.lod.flip, 4) + ", coverage \u00d7" + fmt(a.lod.coverage_ratio, 3)); }
    fig("triangles", fmt(a.triangles_in) + " \u2192 " + fmt(a.triangles_out) + " (bark " + fmt(a.bark_triangles) + ")");
    fig("billboards", fmt(a.billboards) + " in " + fmt(a.atlases) + " atlas(es) " +
        (a.atlas_sizes || []).map(function (s) { return s.join("\u00d7"); }).join(", "));
    fig("textures", fmt(a.texture_mb, 1) + " MB (" + fmt(a.disk_mb, 1) + " MB on disk)");
    fig("bake", fmt(a.seconds_total, 1) + " s: " + Object.keys(a.stages).map(function (s) {
      return s + " " + fmt(a.stages[s], 2); }).join(", "));
    fig("peak memory", fmt(a.peak_rss_mb, 0) + " MB");
    fig("quality", a.quality || "\u2013");
    c.appendChild(dl);
    if (a.warnings.length) {
      var ul = el("ul", {"class": "warnings"});
      a.warnings.forEach(function (w) { ul.appendChild(el("li", null, w)); });
      c.appendChild(ul);
    }
    var keys = Object.keys(a.reasons);
    if (keys.length) {
      var d = el("details"); d.appendChild(el("summary", null, "effect plan (" + keys.length + " reasons)"));
      var rl = el("ul");
      keys.forEach(function (k) { rl.appendChild(el("li", null, k + ": " + a.reasons[k])); });
      d.appendChild(rl); c.appendChild(d);
    }
  }

  update();
  document.body.setAttribute("data-ready", "1");
  if (window.performance && performance.mark) { performance.mark("plantbake-report-ready"); }
}());
