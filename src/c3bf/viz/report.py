"""Markdown + self-contained HTML report of many runs.

:func:`write_report` turns a list of result entries (one per scenario x
barrier) into ``report.md`` and ``report.html`` in one directory.  The HTML
has its CSS inline and references the pictures by *relative* path, so the
directory can be zipped or served as is.  Every piece of user text is
escaped (``html.escape``) before it enters the HTML; markdown table cells
have ``|`` escaped.  No plotting library is needed here.

Expectations
------------
An entry's ``expect`` maps a key to what the scenario promises.  A key that
is a metric name (after flattening, e.g. ``min_clearance_m``) is compared
directly:

* a ``bool``, ``str`` or ``int``: the metric must be equal to it;
* a ``float``: equal within ``1e-9`` relative;
* a 2-sequence ``[lo, hi]`` (either may be ``None``): ``lo <= metric <= hi``;
* a dict with keys ``"min"`` and/or ``"max"``: the same bounds.

Any other key is a behavioural key of a scenario's ``[expect]`` table
(``reverse``, ``passes``, ...) and is evaluated by
:func:`c3bf.sim.metrics.check_expectations` on the full metrics dict
(which also adds ``no_collision``).  For an unfiltered entry (barrier
``"none"``) only ``collides_without_filter`` applies, compared with
``collided``.  The table's ``expectation`` column says ``met`` or lists what
was not.
"""

from __future__ import annotations

import html
import math
import os
import re
import warnings
from pathlib import Path
from typing import Any, Sequence

from c3bf._io import write_text
from c3bf.errors import C3BFInputError

__all__ = ["write_report", "check_expectation", "markdown_to_html"]

#: Metric columns of the summary table by default (those that occur, in this order).
PREFERRED_COLUMNS = (
    "collided",
    "min_clearance_m",
    "min_h",
    "reached_goal",
    "time_to_goal_s",
    "infeasible_steps",
    "filter_time_us_median",
)
_NOT_METRICS = {"scenario", "barrier", "name", "model"}


# --------------------------------------------------------------- formatting
def _fmt(value: Any) -> str:
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        return f"{value:.4g}"
    try:  # numpy scalars
        import numpy as np

        if isinstance(value, np.bool_):
            return "yes" if bool(value) else "no"
        if isinstance(value, np.integer):
            return str(int(value))
        if isinstance(value, np.floating):
            return _fmt(float(value))
    except ImportError:  # pragma: no cover
        pass
    return str(value)


def _scalar(value: Any) -> bool:
    if value is None or isinstance(value, (bool, int, float, str)):
        return True
    try:
        import numpy as np

        return isinstance(value, np.generic)
    except ImportError:  # pragma: no cover
        return False


def _flatten(metrics: dict) -> dict[str, Any]:
    """Scalar metrics; one level of nested dicts becomes ``outer_inner``."""
    flat: dict[str, Any] = {}
    for key, val in metrics.items():
        if isinstance(val, dict):
            for k2, v2 in val.items():
                if _scalar(v2):
                    flat[f"{key}_{k2}"] = v2
        elif _scalar(val):
            flat[str(key)] = val
    return flat


def _md_cell(text: str) -> str:
    return text.replace("\\", "\\\\").replace("|", "\\|").replace("\n", " ")


def _slug(text: str) -> str:
    s = re.sub(r"[^a-zA-Z0-9]+", "-", text).strip("-").lower()
    return s or "section"


# ------------------------------------------------------------- expectations
def _num(value: Any) -> float | None:
    try:
        return float(value)
    except (TypeError, ValueError):
        return None


def _compare(key: str, got: Any, want: Any) -> str | None:
    """Failure text of one metric-name expectation, or None if it holds."""
    if isinstance(want, dict) or isinstance(want, (list, tuple)):
        if isinstance(want, dict):
            unknown = set(want) - {"min", "max"}
            if unknown:
                raise C3BFInputError(f"write_report expect[{key!r}]: expected keys 'min'/'max', got {sorted(want)}")
            lo, hi = want.get("min"), want.get("max")
        else:
            if len(want) != 2:
                raise C3BFInputError(f"write_report expect[{key!r}]: expected [lo, hi], got {want!r}")
            lo, hi = want
        g = _num(got)
        ok = g is not None and not math.isnan(g) and (lo is None or g >= float(lo)) and (hi is None or g <= float(hi))
        return None if ok else f"{key} = {_fmt(got)}, expected in [{_fmt(lo)}, {_fmt(hi)}]"
    if isinstance(want, bool):
        ok = got is not None and not isinstance(got, str) and bool(got) == want
    elif isinstance(want, float):
        g = _num(got)
        ok = g is not None and abs(g - want) <= 1e-9 * max(1.0, abs(want))
    elif isinstance(want, int):
        ok = _num(got) is not None and _num(got) == want
    elif isinstance(want, str):
        ok = got == want
    else:
        raise C3BFInputError(
            f"write_report expect[{key!r}]: expected a bool/int/float/str, [lo, hi] or "
            f"{{'min', 'max'}}, got {type(want).__name__}"
        )
    return None if ok else f"{key} = {_fmt(got)}, expected {_fmt(want)}"


def check_expectation(
    metrics: dict, expect: dict | None, barrier: str = ""
) -> tuple[bool | None, list[str], list[str]]:
    """Compare metrics with an entry's expectations (module docstring).

    Returns
    -------
    (ok, failures, checked) : (bool or None, list of str, list of str)
        ``ok`` is None when nothing could be checked; ``failures`` explains each
        unmet expectation with the value that arrived; ``checked`` names the
        keys evaluated.
    """
    if not expect:
        return None, [], []
    if not isinstance(expect, dict):
        raise C3BFInputError(f"write_report: expected 'expect' to be a dict or None, got {type(expect).__name__}")
    flat = _flatten(metrics)
    failures: list[str] = []
    checked: list[str] = []
    behavioural = {}
    for key, want in expect.items():
        if key in flat:
            checked.append(key)
            msg = _compare(key, flat[key], want)
            if msg:
                failures.append(msg)
        else:
            behavioural[key] = want
    if behavioural and barrier == "none":
        if "collides_without_filter" in behavioural:
            checked.append("collides_without_filter")
            msg = _compare("collided", flat.get("collided"), bool(behavioural["collides_without_filter"]))
            if msg:
                failures.append("collides_without_filter: " + msg)
    elif behavioural:
        from c3bf.sim.metrics import check_expectations

        try:
            res = check_expectations(metrics, behavioural)
        except (KeyError, TypeError, ValueError) as exc:
            failures.append(f"could not check {sorted(behavioural)} (metrics lack {exc})")
        else:
            for key, (ok, why) in res.items():
                checked.append(key)
                if not ok:
                    failures.append(f"{key}: {why}")
    if not checked and not failures:
        return None, [], []
    return not failures, failures, checked


# ----------------------------------------------------------- markdown->html
def _media(m: re.Match) -> str:
    """``![alt](src)``: an image, or a video player for an ``.mp4``; ``[text](href)``: a link (already escaped)."""
    bang, label, src = m.group(1), m.group(2), m.group(3)
    if not bang:
        return f'<a href="{src}">{label}</a>'
    if src.lower().endswith(".mp4"):
        return f'<video controls muted src="{src}" title="{label}" style="max-width:100%"></video>'
    return f'<img alt="{label}" src="{src}" style="max-width:100%">'


def _inline(text: str) -> str:
    """Escape, then render `code`, **bold**, images ``![alt](src)`` (MP4: a video) and links ``[text](href)``."""
    parts = re.split(r"(`[^`]*`)", text)
    out = []
    for part in parts:
        if len(part) >= 2 and part.startswith("`") and part.endswith("`"):
            out.append(f"<code>{html.escape(part[1:-1])}</code>")
        else:
            esc = html.escape(part)
            esc = re.sub(r"(!?)\[([^\]]*)\]\(([^()\s\"]+)\)", _media, esc)
            out.append(re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", esc))
    return "".join(out)


def _split_row(line: str) -> list[str]:
    s = line.strip()
    if s.startswith("|"):
        s = s[1:]
    if s.endswith("|") and not s.endswith("\\|"):
        s = s[:-1]
    cells = re.split(r"(?<!\\)\|", s)
    return [c.strip().replace("\\|", "|") for c in cells]


def markdown_to_html(text: str) -> str:
    """Render the small markdown subset the reports use into escaped HTML.

    Supported: ``#`` headings, pipe tables, ``-``/``*`` bullet lists, fenced
    code blocks, paragraphs, inline code and bold.  Anything else is shown as
    escaped text, so no input can inject markup.
    """
    lines = str(text).splitlines()
    out: list[str] = []
    i = 0
    para: list[str] = []

    def flush() -> None:
        if para:
            out.append("<p>" + _inline(" ".join(para)) + "</p>")
            para.clear()

    while i < len(lines):
        line = lines[i]
        st = line.strip()
        if st.startswith("```"):
            flush()
            j = i + 1
            block = []
            while j < len(lines) and not lines[j].strip().startswith("```"):
                block.append(lines[j])
                j += 1
            out.append("<pre><code>" + html.escape("\n".join(block)) + "</code></pre>")
            i = j + 1
            continue
        m = re.match(r"^(#{1,6})\s+(.*)$", st)
        if m:
            flush()
            lvl = min(len(m.group(1)) + 2, 6)  # nested below the section heading
            out.append(f"<h{lvl}>{_inline(m.group(2))}</h{lvl}>")
            i += 1
            continue
        if st.startswith("|") and i + 1 < len(lines) and re.match(r"^\|?\s*:?-{2,}", lines[i + 1].strip()):
            flush()
            head = _split_row(st)
            rows = []
            j = i + 2
            while j < len(lines) and lines[j].strip().startswith("|"):
                rows.append(_split_row(lines[j]))
                j += 1
            t = ["<table>", "<tr>" + "".join(f"<th>{_inline(c)}</th>" for c in head) + "</tr>"]
            for r in rows:
                t.append("<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>")
            t.append("</table>")
            out.append("\n".join(t))
            i = j
            continue
        if re.match(r"^[-*]\s+", st):
            flush()
            items = []
            while i < len(lines) and re.match(r"^[-*]\s+", lines[i].strip()):
                items.append("<li>" + _inline(re.sub(r"^[-*]\s+", "", lines[i].strip())) + "</li>")
                i += 1
            out.append("<ul>" + "".join(items) + "</ul>")
            continue
        if not st:
            flush()
        else:
            para.append(st)
        i += 1
    flush()
    return "\n".join(out)


# ------------------------------------------------------------------- report
_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Helvetica,Arial,sans-serif;margin:2em;color:#222;max-width:1600px}
table{border-collapse:collapse;margin:1em 0;font-size:0.9em}
th,td{border:1px solid #bbb;padding:3px 8px;text-align:right}
th{background:#eee} td.l,th.l{text-align:left}
tr.fail td{background:#fde2e2} tr.ok td.exp{background:#e2f5e2}
.row{display:flex;flex-wrap:wrap;gap:1em;align-items:flex-start}
.col{flex:1 1 420px;min-width:320px} .col img, .col video{width:100%;border:1px solid #ddd;margin-bottom:0.5em}
code{background:#f3f3f3;padding:0 3px} pre{background:#f6f6f6;padding:0.6em;overflow:auto}
"""


def _check_entries(entries: Any) -> list[dict]:
    if not isinstance(entries, (list, tuple)):
        raise C3BFInputError(f"write_report: expected a list of entry dicts, got {type(entries).__name__}")
    checked = []
    for n, e in enumerate(entries):
        if not isinstance(e, dict):
            raise C3BFInputError(f"write_report entry {n}: expected a dict, got {type(e).__name__}")
        for key in ("scenario", "barrier"):
            if not isinstance(e.get(key), str) or not e.get(key):
                raise C3BFInputError(f"write_report entry {n}: expected a non-empty str under {key!r}, got {e.get(key)!r}")
        metrics = e.get("metrics", {})
        if not isinstance(metrics, dict):
            raise C3BFInputError(f"write_report entry {n}: expected 'metrics' to be a dict, got {type(metrics).__name__}")
        images = e.get("images") or []
        if isinstance(images, (str, os.PathLike)) or not isinstance(images, (list, tuple)):
            raise C3BFInputError(f"write_report entry {n}: expected 'images' to be a list of paths, got {images!r}")
        checked.append({**e, "metrics": metrics, "images": list(images), "description": e.get("description") or ""})
    return checked


def _relative(img: Any, out_dir: Path) -> str:
    p = Path(img)
    full = p if p.is_absolute() else out_dir / p
    if not full.exists():
        warnings.warn(f"write_report: image {str(full)!r} does not exist", stacklevel=3)
    rel = os.path.relpath(full, out_dir) if p.is_absolute() else str(p)
    return Path(rel).as_posix()


def _md_media(label: str, src: str) -> str:
    """A Markdown cell for one picture: an image, or a link for a video (Markdown cannot embed MP4)."""
    target = src.replace(" ", "%20")
    if src.lower().endswith(".mp4"):
        return f"[{_md_cell(label)} (MP4)]({target})"
    return f"![{_md_cell(label)}]({target})"


def _check_sections(sections: Sequence[tuple[str, str]] | None, what: str) -> list[tuple[str, str]]:
    out = list(sections or [])
    for n, sec in enumerate(out):
        if not (isinstance(sec, (list, tuple)) and len(sec) == 2 and all(isinstance(s, str) for s in sec)):
            raise C3BFInputError(f"write_report {what}[{n}]: expected (title, markdown_text), got {sec!r}")
    return out


def write_report(
    entries: Sequence[dict],
    out_dir: str | Path,
    title: str = "c3bf report",
    extra_sections: Sequence[tuple[str, str]] | None = None,
    columns: Sequence[str] | None = None,
    intro_sections: Sequence[tuple[str, str]] | None = None,
) -> Path:
    """Write ``out_dir/report.md`` and ``out_dir/report.html``.

    Parameters
    ----------
    entries : sequence of dict
        One per scenario x barrier, with keys ``scenario`` (str), ``barrier``
        (str), ``metrics`` (dict of scalars; one nested level is flattened as
        ``outer_inner``), optional ``description`` (str), ``images`` (paths,
        relative to ``out_dir`` or absolute) and ``expect`` (dict or None; see
        the module docstring).
    out_dir : str or Path
        Directory of the report (created).
    title : str
    extra_sections : sequence of (title, markdown_text), optional
        Appended after the per-scenario sections (e.g. validity tables).
    intro_sections : sequence of (title, markdown_text), optional
        Rendered before the metrics table (e.g. a summary).
    columns : sequence of str, optional
        Metric columns of the table (flattened names, e.g. ``filter_time_us_median``).
        Default: those of :data:`PREFERRED_COLUMNS` that occur, or every scalar
        metric when none of them does.

    Returns
    -------
    Path
        ``out_dir/report.md``; ``report.html`` is written beside it.

    Notes
    -----
    The metrics table has one row per entry (grouped by scenario, in order of
    first appearance), the metric columns, then ``expectation``; a missing
    metric shows as ``—``.
    Per scenario, the images of each barrier are shown side by side.
    """
    items = _check_entries(entries)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    extra = _check_sections(extra_sections, "extra_sections")
    intro = _check_sections(intro_sections, "intro_sections")

    scenarios: list[str] = list(dict.fromkeys(e["scenario"] for e in items))
    ordered = [e for s in scenarios for e in items if e["scenario"] == s]
    flats = [_flatten(e["metrics"]) for e in ordered]
    keys = set().union(*[set(f) for f in flats]) - _NOT_METRICS if flats else set()
    if columns is None:
        columns = [c for c in PREFERRED_COLUMNS if c in keys] or sorted(keys)
    else:
        if isinstance(columns, str) or not all(isinstance(c, str) for c in columns):
            raise C3BFInputError(f"write_report columns: expected a list of metric names, got {columns!r}")
        columns = list(columns)
    exps = [check_expectation(e["metrics"], e.get("expect"), e["barrier"]) for e in ordered]
    exp_txt = [
        "—" if ok is None else (f"met ({', '.join(c)})" if ok else "NOT met: " + "; ".join(f)) for ok, f, c in exps
    ]
    images = [[_relative(img, out) for img in e["images"]] for e in ordered]

    # ---------------------------------------------------------------- md
    md = [f"# {title}", ""]
    for sec_title, text in intro:
        md += [f"## {sec_title}", "", text, ""]
    md += ["## Metrics", ""]
    header = ["scenario", "barrier"] + columns + ["expectation"]
    md.append("| " + " | ".join(_md_cell(h) for h in header) + " |")
    md.append("|" + "|".join(["---"] * len(header)) + "|")
    for e, f, x in zip(ordered, flats, exp_txt):
        cells = [e["scenario"], e["barrier"]] + [_fmt(f.get(c)) for c in columns] + [x]
        md.append("| " + " | ".join(_md_cell(c) for c in cells) + " |")
    md.append("")
    for s in scenarios:
        group = [(e, im) for e, im in zip(ordered, images) if e["scenario"] == s]
        md += [f"## Scenario: {s}", ""]
        desc = next((e["description"] for e, _ in group if e["description"]), "")
        if desc:
            md += [desc, ""]
        n_img = max((len(im) for _, im in group), default=0)
        if n_img:
            md.append("| " + " | ".join(_md_cell(e["barrier"]) for e, _ in group) + " |")
            md.append("|" + "|".join(["---"] * len(group)) + "|")
            for r in range(n_img):
                md.append(
                    "| "
                    + " | ".join(
                        _md_media(e["barrier"], im[r]) if r < len(im) else ""
                        for e, im in group
                    )
                    + " |"
                )
            md.append("")
    for sec_title, text in extra:
        md += [f"## {sec_title}", "", text, ""]
    md_path = out / "report.md"
    write_text(md_path, "\n".join(md))  # atomic: temp file + rename

    # -------------------------------------------------------------- html
    esc = html.escape
    h = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{esc(title)}</title>",
        f"<style>{_CSS}</style></head><body>",
        f"<h1>{esc(title)}</h1>",
        *[f"<h2>{esc(t)}</h2>\n{markdown_to_html(x)}" for t, x in intro],
        "<h2>Metrics</h2>",
        "<table>",
        "<tr>" + "".join(f'<th class="l">{esc(c)}</th>' if n < 2 else f"<th>{esc(c)}</th>"
                         for n, c in enumerate(header)) + "</tr>",
    ]
    for e, f, x, (ok, _, _) in zip(ordered, flats, exp_txt, exps):
        cls = "" if ok is None else (' class="ok"' if ok else ' class="fail"')
        link = f'<a href="#{esc(_slug(e["scenario"]))}">{esc(e["scenario"])}</a>'
        cells = [f'<td class="l">{link}</td>', f'<td class="l">{esc(e["barrier"])}</td>']
        cells += [f"<td>{esc(_fmt(f.get(c)))}</td>" for c in columns]
        cells.append(f'<td class="l exp">{esc(x)}</td>')
        h.append(f"<tr{cls}>" + "".join(cells) + "</tr>")
    h.append("</table>")
    for s in scenarios:
        group = [(e, im) for e, im in zip(ordered, images) if e["scenario"] == s]
        h.append(f'<h2 id="{esc(_slug(s))}">Scenario: {esc(s)}</h2>')
        desc = next((e["description"] for e, _ in group if e["description"]), "")
        if desc:
            h.append(f"<p>{esc(desc)}</p>")
        h.append('<div class="row">')
        for e, im in group:
            h.append(f'<div class="col"><h3>{esc(e["barrier"])}</h3>')
            for src in im:
                if src.lower().endswith(".mp4"):
                    h.append(f'<video src="{esc(src, quote=True)}" controls loop muted></video>')
                else:
                    h.append(f'<a href="{esc(src, quote=True)}"><img src="{esc(src, quote=True)}" '
                             f'alt="{esc(s + " / " + e["barrier"], quote=True)}"></a>')
            h.append("</div>")
        h.append("</div>")
    for sec_title, text in extra:
        h.append(f"<h2>{esc(sec_title)}</h2>")
        h.append(markdown_to_html(text))
    h.append("</body></html>")
    write_text(out / "report.html", "\n".join(h))
    return md_path
