// Sorting and filtering for the study's tables, and search within rule text: no libraries,
// so the site opens from the file system with nothing fetched.
(function () {
  "use strict";
  function cellValue(row, index, type) {
    var cell = row.cells[index];
    var raw = cell.getAttribute("data-value");
    if (raw === null) { raw = cell.textContent.trim(); }
    if (type === "number") {
      var x = parseFloat(raw);
      return isNaN(x) ? -Infinity : x;
    }
    return raw.toLowerCase();
  }
  document.querySelectorAll("table.sortable").forEach(function (table) {
    var heads = table.tHead.rows[table.tHead.rows.length - 1].cells;
    Array.prototype.forEach.call(heads, function (th, index) {
      var type = th.getAttribute("data-type");
      if (!type) { return; }
      th.addEventListener("click", function () {
        var descending = !th.classList.contains("sorted-desc");
        Array.prototype.forEach.call(heads, function (h) {
          h.classList.remove("sorted-asc", "sorted-desc");
        });
        th.classList.add(descending ? "sorted-desc" : "sorted-asc");
        var body = table.tBodies[0];
        var rows = Array.prototype.slice.call(body.rows);
        rows.sort(function (a, b) {
          var x = cellValue(a, index, type), y = cellValue(b, index, type);
          var order = x < y ? -1 : (x > y ? 1 : 0);
          return descending ? -order : order;
        });
        rows.forEach(function (r) { body.appendChild(r); });
      });
    });
  });
  var filter = document.getElementById("filter");
  if (filter) {
    filter.addEventListener("input", function () {
      var words = filter.value.toLowerCase().split(/\s+/).filter(Boolean);
      document.querySelectorAll("#comparison tbody tr").forEach(function (row) {
        var text = row.textContent.toLowerCase();
        row.hidden = !words.every(function (w) { return text.indexOf(w) >= 0; });
      });
    });
  }
  document.querySelectorAll("input.rule-search").forEach(function (box) {
    var pre = document.getElementById(box.getAttribute("data-target"));
    var lines = pre.textContent.split("\n");
    box.addEventListener("input", function () {
      var q = box.value.toLowerCase();
      pre.textContent = q ? lines.filter(function (l) {
        return l.toLowerCase().indexOf(q) >= 0;
      }).join("\n") : lines.join("\n");
    });
  });
  var data = document.getElementById("replay-data");
  if (data) {
    var replay = JSON.parse(data.textContent);
    var slider = document.getElementById("replay-slider");
    var timer = null;
    var show = function (i) {
      var s = replay.steps[i];
      slider.value = i;
      document.getElementById("replay-grid").textContent = s.grid;
      document.getElementById("replay-where").textContent =
        "step " + s.t + " of " + (replay.steps.length - 1) + ", battery " + s.battery;
      var caption = s.action === null ? s.rule_text :
        "agent: " + s.action + (s.rule === null ? "; no rule fires" :
          "; rule " + s.rule + " says " + s.rule_action +
          (s.rule_action === s.action ? " (agrees)" : " (differs)") + ": " + s.rule_text);
      document.getElementById("replay-caption").textContent = caption;
    };
    var step = function (d) {
      var i = Math.min(replay.steps.length - 1, Math.max(0, Number(slider.value) + d));
      show(i);
      return i;
    };
    document.getElementById("replay-prev").addEventListener("click", function () { step(-1); });
    document.getElementById("replay-next").addEventListener("click", function () { step(1); });
    slider.addEventListener("input", function () { show(Number(slider.value)); });
    document.getElementById("replay-play").addEventListener("click", function () {
      if (timer) { clearInterval(timer); timer = null; return; }
      timer = setInterval(function () {
        if (step(1) >= replay.steps.length - 1) { clearInterval(timer); timer = null; }
      }, 400);
    });
    show(0);
  }
}());
