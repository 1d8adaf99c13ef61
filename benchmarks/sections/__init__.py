"""The benchmark sections, in the order they run and print.

A section is a module with:

- ``NAME``: its name for ``run.py --sections NAME,...``; ``TITLE``: one line for the progress log;
- ``KEYS``: the top-level result keys it fills;
- ``run(mode, ctx) -> dict``: measures, returns {key: result} for its KEYS (``ctx.threads``: the
  Embree thread count, ``ctx.log(text)``: progress on stderr, ``ctx.results``: what the
  sections before it returned);
- ``summary(res) -> dict``: its headline figures for ``res["summary"]``;
- ``SUMMARY_ROWS``: [(summary key, label, unit)] for the tables; ``TARGETS``: {summary key:
  (operator ">=" or "<", target, meaning)};
- optionally ``PROBES``: {name: function} run in a child process by ``run.py --probe NAME``
  (answering one tagged JSON line), ``table_lines(res)`` / ``markdown_lines(res)``: extra lines
  for the plain-text table and the Markdown.

Registering another section (bounced light, a distributed run) is one line below: put its module
in this folder (``from .. import common, scenes`` for the shared helpers) and add
``("NAME", "module")`` to SECTIONS. Every mode in ``common.MODES`` must give it its sizes (add
fields with defaults to ``common.Mode``).
"""
from __future__ import annotations

import importlib

#: (name, module in this package), in run order.
SECTIONS = [
    ("shadow", "embree"),
    ("kernel", "kernels"),
    ("demo", "demo"),
    ("scaling", "scaling"),
    ("process", "process"),
    ("indirect", "indirect"),
    ("groups", "groups"),
    ("distributed", "distributed"),
]


def load(names=None) -> list:
    """The section modules named in ``names`` (every section when None), in SECTIONS order."""
    known = [n for n, _ in SECTIONS]
    if names is not None:
        unknown = sorted(set(names) - set(known))
        if unknown:
            raise ValueError(f"unknown section(s) {', '.join(unknown)} (have: {', '.join(known)})")
    return [importlib.import_module(f".{mod}", __name__) for n, mod in SECTIONS
            if names is None or n in names]


def all_targets() -> dict:
    """Every section's TARGETS, in section order."""
    out = {}
    for sec in load():
        out.update(sec.TARGETS)
    return out


def all_summary_rows() -> list:
    return [row for sec in load() for row in sec.SUMMARY_ROWS]
