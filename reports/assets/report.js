/* dpp report: draws the figures from their JSON blocks with plotly.js (a file beside the
   page, no network) and filters the episode table. Sets data-ready="1" on <html> when
   every figure is drawn (data-rendered: how many were drawn, data-failed: how many failed). */
(function () {
  "use strict";
  var root = document.documentElement;
  var t0 = (window.performance && performance.now) ? performance.now() : 0;
  var CONFIG = {displaylogo: false, responsive: true, typesetMath: false, showSendToCloud: false,
                showLink: false, modeBarButtonsToRemove: ["sendDataToCloud"]};

  function fail(el, why) {
    el.className += " failed";
    el.textContent = "This figure could not be drawn: " + why;
  }

  function drawAll() {
    var nodes = Array.prototype.slice.call(document.querySelectorAll("div.plot[data-fig]"));
    var drawn = 0, failed = 0, i = 0;
    function done() {
      root.setAttribute("data-rendered", String(drawn));
      root.setAttribute("data-failed", String(failed));
      root.setAttribute("data-render-ms", String(Math.round(((window.performance && performance.now) ?
        performance.now() : 0) - t0)));
      root.setAttribute("data-ready", "1");
    }
    function next() {
      if (i >= nodes.length) { done(); return; }
      var el = nodes[i++];
      var spec;
      try {
        spec = JSON.parse(document.getElementById(el.getAttribute("data-fig")).textContent);
      } catch (e) { failed++; fail(el, "bad figure data"); next(); return; }
      if (typeof window.Plotly === "undefined") { failed++; fail(el, "assets/plotly.min.js is missing"); next(); return; }
      var p;
      try { p = window.Plotly.newPlot(el, spec.data, spec.layout, CONFIG); }
      catch (e) { failed++; fail(el, String(e)); next(); return; }
      p.then(function () { drawn++; el.setAttribute("data-drawn", "1"); next(); },
             function (e) { failed++; fail(el, String(e)); next(); });
    }
    next();
  }

  function filterTable() {
    var input = document.getElementById("episode-filter");
    var table = document.getElementById("episode-table");
    if (!input || !table) { return; }
    var rows = Array.prototype.slice.call(table.tBodies[0].rows);
    var text = rows.map(function (r) { return r.textContent.toLowerCase(); });
    input.addEventListener("input", function () {
      var q = input.value.toLowerCase().trim();
      for (var k = 0; k < rows.length; k++) {
        rows[k].style.display = (!q || text[k].indexOf(q) >= 0) ? "" : "none";
      }
    });
  }

  function start() { filterTable(); drawAll(); }
  if (document.readyState === "loading") { document.addEventListener("DOMContentLoaded", start); }
  else { start(); }
})();
