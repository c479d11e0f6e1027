"""Rule extractors behind one plugin interface (entry-point group ``dzrules.extractors``)."""

from dzenv.plumbing.plugins import PluginLoadError  # one error for every failing plugin
from extractors.base import (
    ENTRY_POINT_GROUP,
    Experience,
    Extractor,
    Transitions,
    UnknownExtractorError,
    available_extractors,
    extractor_class,
    make_extractor,
)
from extractors.ruleset import NO_RULE, Predicate, Rule, RuleSet

__all__ = ["ENTRY_POINT_GROUP", "Experience", "Extractor", "NO_RULE", "PluginLoadError",
           "Predicate", "Rule", "RuleSet", "Transitions", "UnknownExtractorError",
           "available_extractors", "extractor_class", "make_extractor"]
