"""Rule files: the thesis's text format (parser errors with line numbers), JSON, readable text."""

import json
import re

import numpy as np
import pytest

from dzenv.keys import pack_key
from dzenv.layout import parse_map
from extractors.formats import (
    RuleFormatError,
    from_json,
    parse_readable,
    parse_thesis_text,
    read_rule_file,
    read_rules_json,
    read_thesis_file,
    rule_text,
    text_lines,
    to_json,
    to_readable,
    to_thesis_text,
    write_rules_json,
    write_thesis_text,
)
from extractors.ruleset import Predicate, Rule, RuleSet

# The thesis's printed example (Figure 5.3), as print_rules writes it.
THESIS_EXAMPLE = """IF

. . . C
A S . C
. C C .
X . . C

. . S C
A C C .
. S S C
X C . S

THEN Right

----

"""


def key_of(layout: str) -> int:
    grid, (r, c) = parse_map(layout)
    return int(pack_key(grid, r, c, 0, 1))


def same_rules(a: RuleSet, b: RuleSet) -> bool:
    return to_json(a) == to_json(b)


def test_thesis_example_parses_to_its_two_states():
    rs = parse_thesis_text(THESIS_EXAMPLE)
    assert (rs.n_rows, rs.n_cols) == (4, 4)
    assert len(rs) == 1 and rs.rules[0].action == 3
    want = sorted([key_of(". . . C\nA S . C\n. C C .\nX . . C"),
                   key_of(". . S C\nA C C .\n. S S C\nX C . S")])
    assert rs.rules[0].states.tolist() == want


def test_thesis_text_round_trip_and_line_count():
    rs = parse_thesis_text(THESIS_EXAMPLE)
    text = to_thesis_text(rs)
    # Same lines as the thesis's writer, states in key order.
    assert sorted(text.split("\n\n")) == sorted(THESIS_EXAMPLE.split("\n\n"))
    assert same_rules(parse_thesis_text(text), rs)
    assert text_lines(rs) == len(text.splitlines()) == 16


def test_writer_streams_atomically_and_counts_lines(tmp_path):
    rng = np.random.default_rng(0)
    grids = rng.integers(0, 4, (3000, 3, 3)).astype(np.int8)
    rows, cols = rng.integers(0, 3, 3000), rng.integers(0, 3, 3000)
    grids[np.arange(3000), rows, cols] = 0  # the format keeps states with the agent on empty
    keys = np.unique([pack_key(g, r, c, 0, 1) for g, r, c in zip(grids, rows, cols,
                                                                          strict=True)])
    rs = RuleSet([Rule(0, states=keys[:1000]), Rule(2, states=keys[1000:])], 3, 3, 20)
    path = tmp_path / "rules.txt"
    path.write_text("old")
    write_thesis_text(rs, path)
    assert [p.name for p in tmp_path.iterdir()] == ["rules.txt"]
    text = path.read_text()
    assert len(text.splitlines()) == text_lines(rs) == 2 * 6 + len(keys) * 4
    back = read_thesis_file(path)
    assert same_rules(back, parse_thesis_text(text))
    assert back.rules[0].states.tolist() == keys[:1000].tolist()


def test_writer_refuses_predicates_and_keeps_the_old_file(tmp_path):
    rs = RuleSet([Rule(1, predicates=(Predicate("up", ("wall",)),))], 4, 4, 20)
    path = tmp_path / "rules.txt"
    path.write_text("old")
    with pytest.raises(ValueError, match="predicates"):
        write_thesis_text(rs, path)
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["rules.txt"]


def test_agent_cell_reads_as_empty_as_in_the_thesis():
    # The agent drawn over a charger: the format cannot say what lies beneath.
    grid = np.array([[3, 0], [0, 2]], dtype=np.int8)
    rs = RuleSet([Rule(0, states=[pack_key(grid, 0, 0, 0, 1)])], 2, 2, 20)
    back = parse_thesis_text(to_thesis_text(rs))
    grid[0, 0] = 0
    assert back.rules[0].states.tolist() == [pack_key(grid, 0, 0, 0, 1)]


@pytest.mark.parametrize("text, line, fragment", [
    ("IF\n\n. Z\nA .\n\nTHEN Up\n", 3, "unknown symbol 'Z'"),
    ("IF\n\n. .\nA . .\n\nTHEN Up\n", 4, "ragged"),
    ("IF\n\n. .\nA .\n\nIF\n\nA .\n. .\n\nTHEN Up\n", 6, "no THEN"),
    ("IF\n\n. .\nA .\n\n", 5, "no THEN (end of file)"),
    ("IF\n\n. .\nA .\n\nTHEN Jump\n", 6, "unknown action 'Jump'"),
    ("IF\n\n. .\nA .\n\nTHEN\n", 6, "unknown action ''"),
    ("IF\n\n. .\n. .\n\nTHEN Up\n", 3, "no agent"),
    ("IF\n\nA .\nA .\n\nTHEN Up\n", 3, "2 agents"),
    ("IF\n\n. .\nA .\n\n. . .\nA . .\n\nTHEN Up\n", 6, "is 2x3, the first grid (line 3)"),
    ("IF\n\n. .\nA .\n\nTHEN Up\n\n----\n\nIF\n\n. . .\nA . .\n\nTHEN Up\n", 12, "2x3"),
    ("IF\n\n. .\nA .\n\n----\n", 6, "missing THEN"),
    (". .\nA .\n", 1, "before the first IF"),
    ("IF\n\n. .\nA .\n\nTHEN Up\n. .\n", 7, "after THEN"),
    ("THEN Up\n", 1, "THEN without"),
    ("IF\n\nTHEN Up\n", 3, "lists no states"),
    ("IF x\n", 1, "only 'IF'"),
    ("", None, "no rules found"),
])
def test_parser_errors_name_the_line(text, line, fragment):
    with pytest.raises(RuleFormatError) as info:
        parse_thesis_text(text)
    assert info.value.line == line
    assert fragment in str(info.value)
    if line is not None:
        assert str(info.value).startswith(f"line {line}: ")


def test_parser_checks_a_given_shape_and_is_a_value_error():
    with pytest.raises(ValueError, match="line 3: .*2x2, the expected shape is 3x3"):
        parse_thesis_text("IF\n\n. .\nA .\n\nTHEN Up\n", n_rows=3, n_cols=3)


def test_parser_tolerates_missing_separator_and_surrounding_spaces():
    rs = parse_thesis_text("IF\n  . A  \n. S\n\nTHEN Left\nIF\n\nA .\n. .\n\nTHEN Down\n")
    assert [r.action for r in rs.rules] == [2, 1]


def test_undecodable_file_names_the_line(tmp_path):
    path = tmp_path / "bad.txt"
    path.write_bytes(b"IF\n\n. \xff\nA .\n")
    with pytest.raises(RuleFormatError, match="line 3: not UTF-8"):
        read_thesis_file(path)


def mixed_ruleset() -> RuleSet:
    return RuleSet(
        [Rule(2, predicates=(Predicate("up", ("obstacle",)), Predicate("survivor", ("left",))),
              support=1234, confidence=0.97, stats={"pm": 3, "ig": 0.1 + 0.2}),
         Rule(0, predicates=(Predicate("right", ("charger", "empty")),), support=5,
              confidence=1 / 3, stats={"nested": {"a": [1, 2.5, None]}}),
         Rule(3, states=[key_of(". A\nS C"), key_of("A .\n. .")], support=2, confidence=0.5),
         Rule(1, predicates=(), support=7, confidence=0.0)],
        2, 2, 17, meta={"extractor": "test", "params": {"k": 3, "alpha": 1e-7}})


def test_json_round_trips_exactly(tmp_path):
    rs = mixed_ruleset()
    back = from_json(to_json(rs))
    assert same_rules(back, rs)
    assert back.rules[0].confidence == 0.97 and back.rules[0].stats["ig"] == 0.1 + 0.2
    assert back.rules[1].confidence == 1 / 3
    assert back.rules[1].predicates[0].values == ("empty", "charger")
    assert back.rules[2].states.dtype == np.int64
    assert back.meta == rs.meta and back.max_battery == 17
    write_rules_json(rs, tmp_path / "r.json")
    assert same_rules(read_rules_json(tmp_path / "r.json"), rs)


def test_json_converts_numpy_values():
    rs = RuleSet([Rule(0, predicates=(), stats={"n": np.int64(3), "x": np.float32(0.5),
                                                "v": np.arange(3)})], 4, 4, 20,
                 meta={"b": np.bool_(True)})
    back = from_json(to_json(rs))
    assert back.rules[0].stats == {"n": 3, "x": 0.5, "v": [0, 1, 2]} and back.meta == {"b": True}


@pytest.mark.parametrize("text, fragment", [
    ("{", "line 1: not valid JSON"),
    ('{"format": "other"}', "not a dzrules-rules"),
    ('{"format": "dzrules-rules", "version": 9}', "version 9"),
    ('{"format": "dzrules-rules", "version": 1, "rules": [{"action": "Jump"}], "n_rows": 2,'
     '"n_cols": 2, "max_battery": 20}', "unknown action 'Jump'"),
    ('{"format": "dzrules-rules", "version": 1, "rules": [{"action": "Up", "predicates": '
     '[{"feature": "up", "values": ["lava"]}]}], "n_rows": 2, "n_cols": 2, "max_battery": 20}',
     "no value 'lava'"),
    ('{"format": "dzrules-rules", "version": 1, "rules": []}', "damaged"),
])
def test_json_errors(text, fragment):
    with pytest.raises(RuleFormatError, match=fragment):
        from_json(text)


def test_readable_text():
    rs = mixed_ruleset()
    lines = to_readable(rs).splitlines()
    assert lines == [
        "# dzrules rules: 2x2 grid, battery 17; the first rule that fires decides",
        "IF up = obstacle AND survivor = left THEN Left (support 1234, confidence 0.97)",
        "IF right in {empty, charger} THEN Up (support 5, confidence 0.33)",
        "IF state is one of 2 listed states THEN Right (support 2, confidence 0.50)",
        "    e.g. (2 of 2, all):",
        "      A .   . A",
        "      . .   S C",
        "IF TRUE THEN Down (support 7, confidence 0.00)",
    ]
    # Without examples, one line per rule; with one, an evenly spread pick is named "1 of 2".
    assert len(to_readable(rs, examples=0, header=False).splitlines()) == 4
    assert "    e.g. (1 of 2):" in to_readable(rs, examples=1).splitlines()
    assert rule_text(Rule(0, states=[1])).startswith("IF state is one of 1 listed state THEN")
    assert text_lines(rs) == 3 + 6 + 2 * 3
    assert json.loads(to_json(rs))["rules"][2]["states"] == rs.rules[2].states.tolist()


def test_atomic_path_replaces_on_success_and_keeps_the_old_file_on_failure(tmp_path):
    from dzenv.plumbing.files import atomic_path

    target = tmp_path / "f.bin"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("killed mid-write")
    assert target.read_bytes() == b"old" and sorted(tmp_path.iterdir()) == [target]
    with atomic_path(target) as a, atomic_path(target) as b:
        assert a != b  # two writers never share a temporary file
        a.write_bytes(b"first")
        b.write_bytes(b"second")
    assert target.read_bytes() == b"first" and sorted(tmp_path.iterdir()) == [target]


def test_readable_text_reads_back_what_it_wrote():
    rs = mixed_ruleset()
    back = parse_readable(to_readable(rs), exact_source=rs)
    assert (back.n_rows, back.n_cols, back.max_battery) == (2, 2, 17)
    assert [(r.action, r.predicates) for r in back.rules] == \
        [(r.action, r.predicates) for r in rs.rules]
    assert np.array_equal(back.rules[2].states, rs.rules[2].states)
    assert back.rules[0].support == 1234 and back.rules[0].confidence == 0.97
    assert back.default is back.rules[-1]  # a trailing IF TRUE is the default rule


def test_readable_text_edited_by_hand():
    text = ("# dzrules rules: 4x4 grid, battery 20\n"
            "# my edit: go up when a survivor is up\n"
            "IF survivor = up THEN Up\n"
            "  IF battery in {critical, low} AND charger_path = left THEN Left (support 3)\n"
            "IF TRUE THEN Down\n")
    rs = parse_readable(text)
    assert [r.action for r in rs.rules] == [0, 2, 1]
    assert rs.rules[1].predicates == (Predicate("battery", ("critical", "low")),
                                      Predicate("charger_path", ("left",)))
    assert rs.rules[1].support == 3 and rs.default is rs.rules[2]


@pytest.mark.parametrize("line, fragment", [
    ("IF survivor = up THEN Jump", "line 2: unknown action 'Jump'; allowed: Up, Down"),
    ("IF survivr = up THEN Up", "line 2: unknown feature 'survivr'; allowed: up, down"),
    ("IF survivor = north THEN Up", "line 2: feature 'survivor' has no value 'north'; allowed: "
                                    "none, here, up"),
    ("IF survivor up THEN Up", "line 2: expected 'FEATURE = value'"),
    ("WHEN survivor = up DO Up", "line 2: expected 'IF <condition> THEN <action>"),
    ("IF state is one of 3 listed states THEN Up", "line 2: rule 1 lists 3 exact states, which "
                                                   "readable text does not hold"),
])
def test_readable_text_errors_name_the_line(line, fragment):
    with pytest.raises(RuleFormatError, match=re.escape(fragment)):
        parse_readable("# dzrules rules: 4x4 grid, battery 20\n" + line + "\n")


def test_readable_text_needs_a_shape_and_rules():
    with pytest.raises(RuleFormatError, match="no '# dzrules rules"):
        parse_readable("IF TRUE THEN Up\n")
    assert parse_readable("IF TRUE THEN Up\n", 3, 3, 8).n_rows == 3
    with pytest.raises(RuleFormatError, match="no rules found"):
        parse_readable("# dzrules rules: 4x4 grid, battery 20\n")


def test_read_rule_file_reads_every_format_the_project_writes(tmp_path):
    rs = mixed_ruleset()
    exact = RuleSet(rs.rules[2:3], 2, 2, 17)
    (tmp_path / "rules.json").write_text(to_json(rs))
    (tmp_path / "readable.txt").write_text(to_readable(RuleSet(rs.rules[:2], 2, 2, 17)))
    write_thesis_text(exact, tmp_path / "rules.txt")
    assert same_rules(read_rule_file(tmp_path / "rules.json"), rs)
    assert read_rule_file(tmp_path / "readable.txt").rules[1].action == 0
    assert np.array_equal(read_rule_file(tmp_path / "rules.txt", max_battery=17).rules[0].states,
                          exact.rules[0].states)
    (tmp_path / "junk.txt").write_text("hello\n")
    with pytest.raises(RuleFormatError, match="not a rule file"):
        read_rule_file(tmp_path / "junk.txt")
