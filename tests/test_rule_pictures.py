import numpy as np
import pytest

from dzenv.keys import pack_key
from dzenv.layout import parse_map
from extractors.pictures import plot_rules
from extractors.ruleset import Predicate, Rule, RuleSet


def _ruleset(n_extra: int = 0) -> RuleSet:
    grid, (r, c) = parse_map("A . X\n. S .\n. . C")
    rules = [Rule(2, predicates=(Predicate("up", ("obstacle",)),
                                 Predicate("survivor_path", ("left",))), support=9,
                  confidence=0.9),
             Rule(3, states=[pack_key(grid, r, c, 0, 1)], support=1, confidence=1.0)]
    rules += [Rule(0, predicates=(Predicate("battery", ("low",)),)) for _ in range(n_extra)]
    rules.append(Rule(1, predicates=()))
    return RuleSet(rules, 3, 3, 8)


def test_plot_rules_writes_a_png_atomically(tmp_path):
    path = plot_rules(_ruleset(), tmp_path / "rules.png")
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5_000
    assert [p.name for p in tmp_path.iterdir()] == ["rules.png"]  # no temporary left behind


def test_plot_rules_caps_the_panels(tmp_path):
    import matplotlib.image

    small = matplotlib.image.imread(plot_rules(_ruleset(), tmp_path / "a.png", max_rules=2))
    big = matplotlib.image.imread(plot_rules(_ruleset(20), tmp_path / "b.png", max_rules=8))
    # Two panels fit one row; eight take two rows of four: the figure grows with the cap only.
    assert big.shape[0] > small.shape[0] and big.shape[1] > small.shape[1]
    assert np.isfinite(big).all()


def test_plot_rules_failure_leaves_nothing(tmp_path):
    with pytest.raises(ValueError):
        plot_rules(_ruleset(), tmp_path / "rules.unknownformat")
    assert list(tmp_path.iterdir()) == []


def test_every_rule_up_to_64_is_drawn_and_a_larger_set_draws_its_best_supported():
    from extractors.pictures import MAX_DRAWN, drawn_rules

    assert drawn_rules(_ruleset(30)) == list(range(33))  # 32 rules + default: all of them
    rs = _ruleset(100)
    for i, rule in enumerate(rs.rules):
        rule.support = 1000 - i if i % 2 else i  # odd rules carry the most support
    shown = drawn_rules(rs)
    assert len(shown) == MAX_DRAWN and shown == sorted(shown)
    odd = [i for i in range(len(rs.rules)) if i % 2]
    evens = [i for i in shown if not i % 2]
    # The best supported (every odd rule, then the even ones with most), in list order.
    assert set(odd) <= set(shown) and evens == list(range(len(rs.rules) - 1, -1, -2))[::-1][
        -len(evens):]
