"""The rows of the tables as the project prints them: Table 2's columns (:data:`TABLE_HEADER`),
a line of a summary (:func:`table_line`, labelled by :func:`method_label`), a fraction as a
percentage (:func:`percent`), a CD x 10^3 (:func:`cd_cell`)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from deepcad_lit.data.results import PROTOCOL_LABELS


# The paper's four columns, then the two over all test models (an invalid one included):
# the median CD with an invalid model as infinite ("-" when half or more are), and the share
# of models within CD 20 x 10^-3 of their ground truth (functional.chamfer_over_all)
TABLE_HEADER = ("| method | ACC_cmd | ACC_param | median CD | invalid % | median CD, all | "
                "close % |")

TABLE_RULE = "|---|---|---|---|---|---|---|"


def percent(x: float | None, digits: int = 2) -> str:
    """A fraction as the tables print it: ``0.12345`` -> ``"12.35"`` (``digits`` decimals, no
    sign); None (not measured) -> ``"-"``."""
    return "-" if x is None else f"{100 * x:.{digits}f}"


def method_label(method: str, summary: dict[str, Any]) -> str:
    """The table's name of a line: ``method`` with its protocol and, where it is not the
    argmax, its decode, e.g. ``Ours (release protocol)``, ``Ours (strict, valid decode)``.
    A summary that names neither (the paper's lines, older metrics.json) keeps ``method``."""
    tags = []
    if summary.get("protocol"):
        tags.append(PROTOCOL_LABELS.get(summary["protocol"], str(summary["protocol"])))
    if summary.get("decode") not in (None, "argmax"):
        tags.append(f"{summary['decode']} decode")
    return f"{method} ({', '.join(tags)})" if tags else method


def cd_cell(value: float | None) -> str:
    """A CD x 10^3 as the tables print it (3 decimals); None (not measured) -> ``"-"``."""
    return "-" if value is None else f"{value:.3f}"


def table_line(method: str, summary: dict[str, Any]) -> str:
    """The row of Table 2: method (labelled by :func:`method_label`), ACC_cmd %, ACC_param %,
    median CD x 10^3 (the release's, over the valid models), invalid %, then the median CD
    x 10^3 over all models and the close share % (``-`` where a summary has none: the
    paper's rows, older metrics.json, half or more invalid)."""
    return (f"| {method_label(method, summary)} | {percent(summary['acc_cmd'])} | "
            f"{percent(summary['acc_param'])} | {cd_cell(summary['cd_median_x1e3'])} | "
            f"{percent(summary['invalid_ratio'])} | "
            f"{cd_cell(summary.get('cd_median_all_x1e3'))} | "
            f"{percent(summary.get('close_share'))} |")


def table_lines(method: str, summary: dict[str, Any], paper: dict[str, Any] | None = None,
                beside: Sequence[dict[str, Any]] = ()) -> list[str]:
    """The Markdown table: header, rule, our line, the lines of the other protocols
    (``beside``, each labelled), and the paper's line if given."""
    lines = [TABLE_HEADER, TABLE_RULE, table_line(method, summary)]
    lines += [table_line(method, other) for other in beside]
    if paper is not None:
        lines.append(table_line(paper["method"], paper))
    return lines
