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
}());
