"""What produced a set of outputs (:class:`Provenance`): analyses attach it to their results, every output
repeats it in file headers, attributes and figure titles."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Provenance:
    """What produced a set of outputs; every file header, attribute and title repeats it.

    Attributes
    ----------
    title
        The first line: program, version and what was computed (figures show it).
    facts
        Further lines (model, method, input, units), most important first.
    warnings
        Problems found while computing; each is written as ``WARNING: ...`` after the facts.
    """

    title: str
    facts: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()

    def lines(self, *notes: str) -> list[str]:
        """The header lines: title, facts, warnings, then ``notes`` about one particular file."""
        return [self.title, *self.facts, *(f"WARNING: {w}" for w in self.warnings), *notes]

    def text(self) -> str:
        """:meth:`lines` joined by newlines (NetCDF and Parquet attributes)."""
        return "\n".join(self.lines())
