/* dpp report: draws the figures from their JSON blocks with plotly.js (a file beside the
   page, no network) and filters the episode table. Sets data-ready="1" on <html> when
   every figure is drawn (data-rendered: how many were drawn, data-failed: how many failed)
   and data-first-screen (ms since navigation start) once the figures in view are drawn. */
(function () {
  "use strict";
  var root = document.documentElement;
  var t0 = (window.performance && performance.now) ? performance.now() : 0;  /* script start */
  var CONFIG = {displaylogo: false, responsive: true, typesetMath: false, showSendToCloud: false,
                showLink: false, modeBarButtonsToRemove: ["sendDataToCloud"]};

  function fail(el, why) {
    el.className += " failed";
    el.textContent = "This figure could not be drawn: " + why;
  }

  function now() { return (window.performance && performance.now) ? performance.now() : 0; }

  /* Figures on the first screen are drawn first (data-first-screen: ms since navigation
     start when they are done), then the rest in page order, one per task so the page stays
     responsive; a figure scrolled into view jumps the queue. */
  function drawAll() {
    var nodes = Array.prototype.slice.call(document.querySelectorAll("div.plot[data-fig]"));
    var queue = [], drawn = 0, failed = 0, firstDone = false;
    var firstScreen = [];
    var h = window.innerHeight || 1000;
    nodes.forEach(function (el) {
      var r = el.getBoundingClientRect();
      if (r.top < h && r.bottom > 0) { firstScreen.push(el); } else { queue.push(el); }
    });
    queue = firstScreen.concat(queue);
    var pendingFirst = firstScreen.length;
    function finishFirst() {
      if (!firstDone && pendingFirst <= 0) {
        firstDone = true;
        root.setAttribute("data-first-screen", String(Math.round(now())));
      }
    }
    finishFirst();
    function done() {
      root.setAttribute("data-rendered", String(drawn));
      root.setAttribute("data-failed", String(failed));
      root.setAttribute("data-render-ms", String(Math.round(now() - t0)));
      root.setAttribute("data-ready", "1");
    }
    function settle(el, ok, why) {
      if (ok) { drawn++; el.setAttribute("data-drawn", "1"); } else { failed++; fail(el, why); }
      if (firstScreen.indexOf(el) >= 0) { pendingFirst--; finishFirst(); }
    }
    function draw(el, cb) {
      var spec;
      el.setAttribute("data-started", "1");
      try {
        spec = JSON.parse(document.getElementById(el.getAttribute("data-fig")).textContent);
      } catch (e) { settle(el, false, "bad figure data"); cb(); return; }
      if (typeof window.Plotly === "undefined") { settle(el, false, "assets/plotly-cartesian.min.js is missing"); cb(); return; }
      var p;
      try { p = window.Plotly.newPlot(el, spec.data, spec.layout, CONFIG); }
      catch (e) { settle(el, false, String(e)); cb(); return; }
      p.then(function () { settle(el, true); cb(); }, function (e) { settle(el, false, String(e)); cb(); });
    }
    function next() {
      while (queue.length && queue[0].getAttribute("data-started")) { queue.shift(); }
      if (!queue.length) { if (drawn + failed === nodes.length) { done(); } return; }
      draw(queue.shift(), function () { setTimeout(next, 0); });
    }
    if ("IntersectionObserver" in window) {
      var io = new IntersectionObserver(function (entries) {
        entries.forEach(function (en) {
          if (en.isIntersecting && !en.target.getAttribute("data-started")) {
            var k = queue.indexOf(en.target);
            if (k > 0) { queue.splice(k, 1); queue.unshift(en.target); }
          }
        });
      }, {rootMargin: "200px"});
      nodes.forEach(function (el) { io.observe(el); });
    }
    if (!nodes.length) { done(); return; }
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
