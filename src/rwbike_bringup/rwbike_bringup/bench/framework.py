"""The bench's section framework: a section's tables (:class:`Section`), its registration
(:class:`BenchSection`), its error (:class:`BenchError`), the DDS isolation of its runs.

A section is a function ``function(options) -> Section | list[Section]`` of the parsed
options of ``python -m rwbike_bringup.bench`` (:mod:`rwbike_bringup.bench.cli`, which
lists the sections in :data:`rwbike_bringup.bench.cli.SECTIONS`; a section that needs
options of its own adds them there). ``docs/benchmarks.md`` says how to add one.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from dataclasses import dataclass, field

from rwbike_bringup.output import format_table
from rwbike_bringup.processes import isolate_dds

#: ROS domain of the bench's processes when ``ROS_DOMAIN_ID`` is not set.
DEFAULT_DOMAIN_ID = 91


class BenchError(RuntimeError):
    """A bench run could not be measured (a process failed, a run never started); the
    message says what. ``python -m rwbike_bringup.bench`` prints it, no traceback."""


def ensure_isolation() -> str:
    """This process's and its children's DDS isolation: the domain id in use (a string).

    ``ROS_DOMAIN_ID`` is kept when set, else :data:`DEFAULT_DOMAIN_ID`; discovery stays on
    this host (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) unless set otherwise. Must run
    before a probe is made (its context takes the domain then).
    """
    return isolate_dds(DEFAULT_DOMAIN_ID)


@dataclass
class Section:
    """The result of one bench section: a table with a title, and notes.

    Attributes
    ----------
    name : str
        Short name (``--section`` selects by it).
    title : str
        One line saying what was measured.
    columns : list of str
        Keys of each row, in print order.
    rows : list of dict
        One dict per measured item (numbers in SI units; names say the unit).
    notes : list of str
        Remarks printed under the table (reference, conditions).
    """

    name: str
    title: str
    columns: list
    rows: list
    notes: list = field(default_factory=list)

    def as_dict(self) -> dict:
        """Plain data for JSON output."""
        return {'name': self.name, 'title': self.title, 'columns': list(self.columns),
                'rows': list(self.rows), 'notes': list(self.notes)}

    def text(self) -> str:
        """The section as printed text."""
        def cell(value):
            if isinstance(value, float):
                return f'{value:.4g}' if math.isfinite(value) else str(value)
            return str(value)
        body = [[cell(row.get(c, '')) for c in self.columns] for row in self.rows]
        lines = [f'== {self.title}', format_table(self.columns, body)]
        lines += [f'   {note}' for note in self.notes]
        return '\n'.join(lines)


@dataclass(frozen=True)
class BenchSection:
    """A registered bench section.

    Attributes
    ----------
    name : str
        Name for ``--only`` / ``--section``.
    description : str
        One line for ``--help``.
    function : callable
        ``function(options) -> Section`` or a list of them.
    """

    name: str
    description: str
    function: Callable[[argparse.Namespace], Section | list[Section]]

    def run(self, options: argparse.Namespace) -> list[Section]:
        """Run the section with the parsed options; its tables."""
        result = self.function(options)
        return [result] if isinstance(result, Section) else list(result)
