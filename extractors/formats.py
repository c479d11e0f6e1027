"""Rule files: the thesis's text format, JSON, and one readable line per rule.

The thesis's format (chapter 5's example, chapter 6's parser) lists, per rule::

    IF
    <blank>
    . . . C          one grid per state: rows of ``. X S C A``, single spaces between cells,
    A S . C          the agent ``A`` drawn over its cell
    <blank>          a blank line after each grid
    THEN Right
    <blank>
    ----
    <blank>

The format is lossy in one way the thesis shares: the cell under the agent is not written, and
reads back as empty. A state whose agent stands on a charger (or, under thesis rules, an
obstacle) therefore comes back as a different key. Everything else round-trips exactly.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from dzenv.keys import key_space_size, pack_key, unpack_keys
from dzenv.plumbing.files import atomic_write
from dzenv.vocabularies import DEFAULT_VOCABULARY
from dzenv.world import ACTION_NAMES, CELL_SYMBOLS
from extractors.ruleset import Predicate, Rule, RuleSet

JSON_FORMAT = "dzrules-rules"
JSON_VERSION = 1
_CODES = {s: i for i, s in enumerate(CELL_SYMBOLS)}
_SYMBOL_BYTES = np.frombuffer("".join(CELL_SYMBOLS).encode(), dtype=np.uint8)
_CHUNK_STATES = 50_000  # states per write: bounded memory, few system calls


class RuleFormatError(ValueError):
    """A rule file that cannot be read; ``line`` is the 1-based line number, when known."""

    def __init__(self, message: str, line: int | None = None):
        self.line = line
        super().__init__(f"line {line}: {message}" if line is not None else message)


# --- thesis text: writing -------------------------------------------------------------------
def _require_exact(ruleset: RuleSet) -> None:
    for i, rule in enumerate(ruleset.body):
        if not rule.is_exact:
            raise ValueError(f"rule {i} has predicates: the thesis's text format lists exact "
                             "states only; use to_readable() or to_json() for predicate rules")


def _grid_block(keys: np.ndarray, n_rows: int, n_cols: int) -> str:
    """The grids of many states, each followed by a blank line, built as one byte array:
    a Python loop per cell would take minutes for the thesis's 30 million lines."""
    grids, rows, cols, _ = unpack_keys(keys, n_rows, n_cols, 1)
    n = len(keys)
    chars = _SYMBOL_BYTES[grids]
    chars[np.arange(n), rows, cols] = ord("A")
    line_len = 2 * n_cols  # W symbols, W - 1 spaces, a newline
    block = np.full((n, n_rows * line_len + 1), ord(" "), dtype=np.uint8)
    body = block[:, : n_rows * line_len].reshape(n, n_rows, line_len)
    body[:, :, 0::2] = chars
    body[:, :, -1] = ord("\n")
    block[:, -1] = ord("\n")
    return block.tobytes().decode("ascii")


def iter_thesis_text(ruleset: RuleSet, chunk_states: int = _CHUNK_STATES) -> Iterator[str]:
    """The thesis text in chunks of at most ``chunk_states`` grids, for streaming. The format
    has no way to say "any other state": a default rule is left out (JSON keeps it)."""
    _require_exact(ruleset)
    for rule in ruleset.body:
        yield "IF\n\n"
        for start in range(0, len(rule.states), chunk_states):
            yield _grid_block(rule.states[start : start + chunk_states],
                              ruleset.n_rows, ruleset.n_cols)
        yield f"THEN {ACTION_NAMES[rule.action]}\n\n----\n\n"


def to_thesis_text(ruleset: RuleSet) -> str:
    return "".join(iter_thesis_text(ruleset))


def write_thesis_text(ruleset: RuleSet, path: str | Path) -> Path:
    """Stream the thesis text to ``path`` atomically; memory stays bounded for any size."""
    _require_exact(ruleset)  # fail before creating anything
    return atomic_write(path, iter_thesis_text(ruleset))


def text_lines(ruleset: RuleSet) -> int:
    """Lines of the written rules, counted without writing them: the thesis text for exact-state
    rules (IF, blank, a grid and a blank per state, THEN, blank, ----, blank), one readable line
    per predicate rule (the thesis format cannot hold predicates)."""
    total = 0
    for rule in ruleset.rules:
        total += 6 + len(rule.states) * (ruleset.n_rows + 1) if rule.is_exact else 1
    return total


# --- thesis text: reading -------------------------------------------------------------------
class _ThesisParser:
    """A line-at-a-time state machine, so that a 30-million-line file streams through."""

    def __init__(self, n_rows: int | None, n_cols: int | None, max_battery: int):
        self.shape = (n_rows, n_cols) if n_rows is not None and n_cols is not None else None
        self.shape_line: int | None = None
        self.max_battery = max_battery
        self.rules: list[Rule] = []
        self.in_body = False      # between IF and THEN
        self.rule_line = 0        # where the current rule's IF stands
        self.keys: list[int] = []
        self.grid: list[list[int]] = []
        self.grid_line = 0
        self.agents: list[tuple[int, int]] = []
        self.seen_if = False

    def feed(self, raw: str, n: int) -> None:
        s = raw.strip()
        if not s:
            if self.grid:
                self._end_grid()
            return
        head = s.split(maxsplit=1)[0]
        if head == "IF":
            if s != "IF":
                raise RuleFormatError(f"expected a line holding only 'IF', got {s!r}", n)
            if self.in_body:
                raise RuleFormatError(f"the rule begun at line {self.rule_line} has no THEN "
                                      "before this IF", n)
            self.in_body, self.rule_line, self.keys, self.seen_if = True, n, [], True
        elif head == "THEN":
            if not self.in_body:
                raise RuleFormatError("THEN without a preceding IF", n)
            if self.grid:
                self._end_grid()
            parts = s.split()
            if len(parts) != 2 or parts[1] not in ACTION_NAMES:
                got = parts[1] if len(parts) > 1 else ""
                raise RuleFormatError(f"unknown action {got!r} in {s!r}; allowed: "
                                      f"{', '.join(ACTION_NAMES)}", n)
            if not self.keys:
                raise RuleFormatError(f"the rule begun at line {self.rule_line} lists no states",
                                      n)
            states = np.array(self.keys, dtype=np.int64)
            self.rules.append(Rule(action=ACTION_NAMES.index(parts[1]), states=states,
                                   support=len(np.unique(states))))
            self.in_body = False
        elif set(s) == {"-"}:
            if self.in_body:
                raise RuleFormatError(f"separator '----' inside the rule begun at line "
                                      f"{self.rule_line}: missing THEN", n)
        else:
            if not self.in_body:
                where = "after THEN (missing IF?)" if self.seen_if else "before the first IF"
                raise RuleFormatError(f"grid row {s!r} {where}", n)
            self._row(s, n)

    def _row(self, s: str, n: int) -> None:
        cells = s.split()
        codes = []
        for c, sym in enumerate(cells):
            if sym == "A":
                self.agents.append((len(self.grid), c))
                codes.append(0)  # the thesis's parser: the agent's cell reads as empty
            elif sym in _CODES:
                codes.append(_CODES[sym])
            else:
                raise RuleFormatError(f"unknown symbol {sym!r} in column {c + 1}; allowed: "
                                      ". X S C A, single spaces between cells", n)
        if not self.grid:
            self.grid_line = n
        elif len(codes) != len(self.grid[0]):
            raise RuleFormatError(f"ragged grid: this row has {len(codes)} cells, the grid's "
                                  f"first row (line {self.grid_line}) has {len(self.grid[0])}", n)
        self.grid.append(codes)

    def _end_grid(self) -> None:
        n, where = self.grid_line, f"the grid at line {self.grid_line}"
        if len(self.agents) != 1:
            what = "no agent 'A'" if not self.agents else f"{len(self.agents)} agents 'A'"
            raise RuleFormatError(f"{where} has {what}; a state has exactly one", n)
        shape = (len(self.grid), len(self.grid[0]))
        if self.shape is None:
            try:
                key_space_size(shape[0], shape[1], 1)
            except ValueError as exc:
                raise RuleFormatError(str(exc), n) from None
            self.shape, self.shape_line = shape, n
        elif shape != self.shape:
            first = (f"the first grid (line {self.shape_line})" if self.shape_line
                     else "the expected shape")
            raise RuleFormatError(f"{where} is {shape[0]}x{shape[1]}, {first} is "
                                  f"{self.shape[0]}x{self.shape[1]}", n)
        (r, c), = self.agents
        grid = np.array(self.grid, dtype=np.int8)
        self.keys.append(int(pack_key(grid, r, c, 0, 1)))
        self.grid, self.agents = [], []

    def finish(self, last_line: int) -> RuleSet:
        if self.in_body:
            raise RuleFormatError(f"the rule begun at line {self.rule_line} has no THEN "
                                  "(end of file)", last_line)
        if self.shape is None:
            raise RuleFormatError("no rules found: expected IF, grids, THEN <action>, ----",
                                  last_line or None)
        return RuleSet(self.rules, self.shape[0], self.shape[1], self.max_battery,
                       meta={"source": "thesis-text"})


def parse_thesis_lines(lines: Iterable[str], n_rows: int | None = None,
                       n_cols: int | None = None, max_battery: int = 20) -> RuleSet:
    """Parse lines of the thesis's format (a file handle streams). ``n_rows``/``n_cols``, when
    given, fix the grid shape; otherwise the first grid sets it. The file does not hold the
    battery, so ``max_battery`` is the caller's."""
    parser = _ThesisParser(n_rows, n_cols, max_battery)
    n = 0
    for n, line in enumerate(lines, start=1):
        parser.feed(line, n)
    return parser.finish(n)


def parse_thesis_text(text: str, n_rows: int | None = None, n_cols: int | None = None,
                      max_battery: int = 20) -> RuleSet:
    return parse_thesis_lines(text.splitlines(), n_rows, n_cols, max_battery)


def read_thesis_file(path: str | Path, n_rows: int | None = None, n_cols: int | None = None,
                     max_battery: int = 20) -> RuleSet:
    """Stream a rule file; undecodable bytes are a ``RuleFormatError`` with the line number."""

    def lines(fh):
        for n, raw in enumerate(fh, start=1):
            try:
                yield raw.decode("utf-8")
            except UnicodeDecodeError:
                raise RuleFormatError("not UTF-8 text", n) from None

    with open(path, "rb") as fh:
        return parse_thesis_lines(lines(fh), n_rows, n_cols, max_battery)


# --- JSON -----------------------------------------------------------------------------------
def _plain(value):
    """numpy scalars and arrays to JSON values (stats and meta may hold them)."""
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON-serialisable")


def _rule_dict(rule: Rule) -> dict:
    return {
        "action": ACTION_NAMES[rule.action],
        "predicates": None if rule.is_exact else [
            {"feature": p.feature, "values": list(p.values)} for p in rule.predicates],
        "states": rule.states.tolist() if rule.is_exact else None,
        "support": int(rule.support),
        "confidence": float(rule.confidence),
        "stats": rule.stats,
    }


def to_json(ruleset: RuleSet, indent: int | None = None) -> str:
    """JSON that ``from_json`` reads back equal: floats are written in full (repr)."""
    doc = {
        "format": JSON_FORMAT, "version": JSON_VERSION,
        "n_rows": ruleset.n_rows, "n_cols": ruleset.n_cols, "max_battery": ruleset.max_battery,
        "vocabulary": ruleset.vocabulary, "step_limit": ruleset.step_limit,
        "meta": ruleset.meta,
        "rules": [_rule_dict(r) for r in ruleset.rules],
    }
    return json.dumps(doc, default=_plain, indent=indent)


def from_json(text: str) -> RuleSet:
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise RuleFormatError(f"not valid JSON: {exc.msg}", exc.lineno) from None
    if not isinstance(doc, dict) or doc.get("format") != JSON_FORMAT:
        raise RuleFormatError(f"not a {JSON_FORMAT} JSON document")
    if doc.get("version") != JSON_VERSION:
        raise RuleFormatError(f"rule file version {doc.get('version')!r} unsupported; "
                              f"this reader knows {JSON_VERSION}")
    rules = []
    try:
        for i, r in enumerate(doc["rules"]):
            if r["action"] not in ACTION_NAMES:
                raise RuleFormatError(f"rule {i}: unknown action {r['action']!r}; allowed: "
                                      f"{', '.join(ACTION_NAMES)}")
            preds = r.get("predicates")
            states = r.get("states")
            rules.append(Rule(
                action=ACTION_NAMES.index(r["action"]),
                predicates=None if preds is None else tuple(
                    Predicate(p["feature"], tuple(p["values"])) for p in preds),
                states=None if states is None else np.array(states, dtype=np.int64),
                support=int(r.get("support", 0)),
                confidence=float(r.get("confidence", 0.0)),
                stats=dict(r.get("stats") or {}),
            ))
        # Files from before vocabularies had names read the symbolic one, without a limit.
        return RuleSet(rules, int(doc["n_rows"]), int(doc["n_cols"]), int(doc["max_battery"]),
                       meta=dict(doc.get("meta") or {}),
                       vocabulary=str(doc.get("vocabulary", DEFAULT_VOCABULARY)),
                       step_limit=int(doc.get("step_limit", 0)))
    except RuleFormatError:
        raise
    except (KeyError, TypeError, ValueError, OverflowError) as exc:
        raise RuleFormatError(f"damaged rule document: {type(exc).__name__}: {exc}") from None


def write_rules_json(ruleset: RuleSet, path: str | Path) -> Path:
    return atomic_write(path, [to_json(ruleset)])


def read_rules_json(path: str | Path) -> RuleSet:
    return from_json(Path(path).read_text(encoding="utf-8"))


# --- readable text --------------------------------------------------------------------------
def _predicate_text(p: Predicate) -> str:
    if len(p.values) == 1:
        return f"{p.feature} = {p.values[0]}"
    return f"{p.feature} in {{{', '.join(p.values)}}}"


def rule_text(rule: Rule) -> str:
    """``IF up = obstacle AND survivor = left THEN Left (support 1234, confidence 0.97)``."""
    if rule.is_exact:
        n = len(rule.states)
        cond = f"state is one of {n} listed state{'s' if n != 1 else ''}"
    else:
        cond = " AND ".join(_predicate_text(p) for p in rule.predicates) or "TRUE"
    # RER's rules carry their match statistics and information gain (extractors.rer).
    rer = (f", PM {rule.stats['PM']:.1f}, NM {rule.stats['NM']:.1f}, IG {rule.stats['IG']:.2f}"
           if {"PM", "NM", "IG"} <= rule.stats.keys() else "")
    return (f"IF {cond} THEN {ACTION_NAMES[rule.action]} "
            f"(support {int(rule.support)}, confidence {rule.confidence:.2f}{rer})")


def example_keys(rule: Rule, n: int) -> np.ndarray:
    """Up to ``n`` of an exact rule's states, spread evenly over its sorted keys (so they are
    the same on every run and not all from one corner of the key space)."""
    if not rule.is_exact or not len(rule.states) or n <= 0:
        return np.empty(0, dtype=np.int64)
    idx = np.unique(np.linspace(0, len(rule.states) - 1, min(n, len(rule.states))).astype(int))
    return rule.states[idx]


def _examples_text(rule: Rule, n_rows: int, n_cols: int, n: int) -> str:
    """A few example states drawn side by side under an exact rule, indented."""
    keys = example_keys(rule, n)
    if not len(keys):
        return ""
    blocks = [_grid_block(keys[i:i + 1], n_rows, n_cols).splitlines()[:n_rows]
              for i in range(len(keys))]
    more = len(rule.states) - len(keys)
    head = f"    e.g. ({len(keys)} of {len(rule.states)}{'' if more else ', all'}):\n"
    lines = ["      " + "   ".join(b[r] for b in blocks) for r in range(n_rows)]
    return head + "\n".join(lines) + "\n"


def readable_header(ruleset: RuleSet) -> str:
    """The comment line that makes readable text self-describing: ``read_readable`` takes
    the grid shape and battery from it."""
    words = (f"# dzrules rules: {ruleset.n_rows}x{ruleset.n_cols} grid, battery "
             f"{ruleset.max_battery}")
    if ruleset.vocabulary != DEFAULT_VOCABULARY:  # symbolic reads no time: the old header
        words += f", vocabulary {ruleset.vocabulary}, step limit {ruleset.step_limit}"
    return words + "; the first rule that fires decides\n"


def to_readable(ruleset: RuleSet, examples: int = 3, header: bool = True) -> str:
    """One line per rule, in decision-list order (the first rule that fires decides). An
    exact-state rule is followed by up to ``examples`` of its states drawn as grids (A the
    agent), since "one of 1317 listed states" alone says nothing about them. ``header``
    starts with ``readable_header``'s comment line."""
    out = [readable_header(ruleset)] if header else []
    for r in ruleset.rules:
        out.append(rule_text(r) + "\n")
        if r.is_exact:
            out.append(_examples_text(r, ruleset.n_rows, ruleset.n_cols, examples))
    return "".join(out)


# --- readable text: reading -----------------------------------------------------------------
_HEADER = re.compile(r"#\s*dzrules rules:\s*(\d+)x(\d+) grid, battery (\d+)"
                     r"(?:, vocabulary ([\w-]+), step limit (\d+))?")
_RULE = re.compile(r"IF\s+(?P<cond>.*?)\s+THEN\s+(?P<action>\w+)\s*(?:\((?P<stats>[^)]*)\))?\s*$")
_EXACT = re.compile(r"state is one of (\d+) listed states?")
_EXAMPLE = re.compile(r"e\.g\. \(|[.XSCA ]+$")
_STAT = re.compile(r"(support|confidence|PM|NM|IG)\s+(-?[0-9.eE+-]+|nan)")


def _parse_predicate(text: str, n: int) -> Predicate:
    if " in " in text:
        feature, _, rest = text.partition(" in ")
        rest = rest.strip()
        if not (rest.startswith("{") and rest.endswith("}")):
            raise RuleFormatError(f"expected 'FEATURE in {{a, b}}', got {text!r}", n)
        values = tuple(v.strip() for v in rest[1:-1].split(",") if v.strip())
    elif "=" in text:
        feature, _, value = text.partition("=")
        values = (value.strip(),)
    else:
        raise RuleFormatError(f"expected 'FEATURE = value' or 'FEATURE in {{a, b}}', got "
                              f"{text!r}", n)
    try:
        return Predicate(feature.strip(), values)
    except ValueError as exc:  # unknown feature or value: the message lists the known ones
        raise RuleFormatError(str(exc), n) from None


def _parse_rule_line(s: str, n: int, index: int, exact_source: RuleSet | None) -> Rule:
    m = _RULE.match(s)
    if m is None:
        raise RuleFormatError(f"expected 'IF <condition> THEN <action> [(support N, ...)]', "
                              f"got {s!r}", n)
    action = m["action"]
    if action not in ACTION_NAMES:
        raise RuleFormatError(f"unknown action {action!r}; allowed: {', '.join(ACTION_NAMES)}",
                              n)
    stats = {k: float(v) for k, v in _STAT.findall(m["stats"] or "")}
    support = int(stats.pop("support", 0))
    confidence = stats.pop("confidence", 0.0)
    cond = m["cond"].strip()
    exact = _EXACT.fullmatch(cond)
    if exact:
        # The readable text names how many states an exact rule lists, not which: they come
        # from the rule set it was written from (the cell's rules.json), rule for rule.
        count = int(exact[1])
        source = (exact_source.rules[index] if exact_source is not None
                  and index < len(exact_source.rules) else None)
        if source is None or not source.is_exact or len(source.states) != count:
            raise RuleFormatError(
                f"rule {index + 1} lists {count} exact states, which readable text does not "
                "hold; read rules.json or rules.txt instead (or keep this file beside the "
                "rules.json it was written from)", n)
        return Rule(ACTION_NAMES.index(action), states=source.states, support=support,
                    confidence=confidence, stats=stats)
    preds = () if cond == "TRUE" else tuple(
        _parse_predicate(part, n) for part in re.split(r"\s+AND\s+", cond))
    return Rule(ACTION_NAMES.index(action), predicates=preds, support=support,
                confidence=confidence, stats=stats)


def parse_readable(text: str, n_rows: int | None = None, n_cols: int | None = None,
                   max_battery: int | None = None, exact_source: RuleSet | None = None
                   ) -> RuleSet:
    """Read ``to_readable``'s text back, perhaps edited by hand: one ``IF ... THEN ...`` line a
    rule, ``#`` comments, indented example grids skipped. The header comment gives the shape
    and battery; arguments given override it. A trailing ``IF TRUE`` rule is the default rule.
    Exact-state rules take their states from ``exact_source`` (see ``_parse_rule_line``)."""
    rules: list[Rule] = []
    shape: list[int | None] = [n_rows, n_cols, max_battery]
    words = (DEFAULT_VOCABULARY, 0)  # vocabulary and step limit, from the header
    last = 0
    for n, raw in enumerate(text.splitlines(), start=1):
        s = raw.strip()
        if not s or (raw[:1].isspace() and _EXAMPLE.match(s)):
            continue  # blank, or the example grids under an exact rule
        if s.startswith("#"):
            m = _HEADER.match(s)
            if m:
                shape = [v if v is not None else int(h)
                         for v, h in zip(shape, m.groups()[:3], strict=True)]
                if m[4] is not None:
                    words = (m[4], int(m[5]))
            continue
        rules.append(_parse_rule_line(s, n, len(rules), exact_source))
        last = n
    if not rules:
        raise RuleFormatError("no rules found: expected lines 'IF <condition> THEN <action>'",
                              last or None)
    if None in shape:
        raise RuleFormatError("no '# dzrules rules: HxW grid, battery B' header: give the "
                              "grid shape and battery")
    if not rules[-1].is_exact and not rules[-1].predicates:
        rules[-1].stats["default"] = True
    try:
        return RuleSet(rules, int(shape[0]), int(shape[1]), int(shape[2]),
                       meta={"source": "readable-text"}, vocabulary=words[0],
                       step_limit=words[1])
    except ValueError as exc:  # a feature the header's vocabulary lacks, an unknown name
        raise RuleFormatError(str(exc)) from None


RULE_FORMATS = ("json", "readable", "thesis")


def sniff_format(text: str) -> str:
    """Which of ``RULE_FORMATS`` a rule file's text is in, from its first meaningful line."""
    for raw in text.splitlines():
        s = raw.strip()
        if not s or (s.startswith("#") and not s.startswith("#!")):
            if s.startswith("# dzrules rules:"):
                return "readable"
            continue
        if s.startswith("{"):
            return "json"
        if s == "IF":
            return "thesis"
        if s.startswith("IF "):
            return "readable"
        raise RuleFormatError(f"not a rule file: expected a JSON document, 'IF' (thesis "
                              f"text) or 'IF <condition> THEN <action>', got {s[:60]!r}")
    raise RuleFormatError("empty rule file")


MAX_RULE_FILE_BYTES = 2 * 2**30  # a rule file is read whole (but thesis text streams)


def read_rule_file(path: str | Path, n_rows: int | None = None, n_cols: int | None = None,
                   max_battery: int | None = None, exact_source: RuleSet | None = None
                   ) -> RuleSet:
    """Any rule file the project writes (``rules.json``, ``rules_readable.txt``, the thesis's
    ``rules.txt``), perhaps edited by hand; a ``RuleFormatError`` names the line at fault.
    Thesis text holds no battery: ``max_battery`` (default 20) supplies it."""
    path = Path(path)
    with open(path, "rb") as fh:
        head = fh.read(4096).decode("utf-8", errors="replace")
    fmt = sniff_format(head if head.strip() else "")
    if fmt == "thesis":
        return read_thesis_file(path, n_rows, n_cols,
                                20 if max_battery is None else max_battery)
    if path.stat().st_size > MAX_RULE_FILE_BYTES:
        raise RuleFormatError(f"{path.stat().st_size} bytes is more than this reader takes "
                              f"({MAX_RULE_FILE_BYTES})")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise RuleFormatError("not UTF-8 text") from None
    if fmt == "json":
        return from_json(text)
    return parse_readable(text, n_rows, n_cols, max_battery, exact_source)
