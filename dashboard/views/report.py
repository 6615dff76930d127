"""Report: the reproduction report (``<store>/report/report.md``, written by ``tirl reproduce``) with
its figures, or how to make it."""

from __future__ import annotations

import re
from pathlib import Path

import streamlit as st

from dashboard import data

IMAGE = re.compile(r"!\[([^\]]*)\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
FIGURE_SUFFIXES = {".png", ".svg", ".jpg", ".jpeg", ".gif", ".webp"}

st.title("Report")
root = Path(data.store_root())
report_dir = root / "report"
report_md = report_dir / "report.md"


def inside_report(target: Path) -> Path | None:
    """The figure file if it lies inside the report folder (symlinks resolved), else None."""
    try:
        resolved = target.resolve()
        base = report_dir.resolve()
    except (OSError, RuntimeError):
        return None
    if not resolved.is_relative_to(base) or not resolved.is_file() or resolved.suffix.lower() not in FIGURE_SUFFIXES:
        return None
    return resolved


def show_figure(path: Path, caption: str) -> None:
    if path.suffix.lower() == ".svg":
        st.image(path.read_text(errors="replace"), caption=caption or path.name)
    else:
        st.image(str(path), caption=caption or path.name)


if not report_md.is_file():
    st.info(f"No report in `{report_dir}` yet. Make it with\n\n"
            f"```bash\ntirl reproduce --quick --out {root}\n```\n\n"
            "(`--quick`: 3 seeds, sparsities 0, 0.6, 1.0; without it the paper's full grid, 20 seeds). It runs Exp 1–4, "
            "the no-teacher baseline and the readings into this store, then writes `report/report.md` and its figures.",
            icon=":material/article:")
    st.stop()

try:
    text = report_md.read_text(errors="replace")
except OSError as exc:
    st.error(f"Could not read {report_md}: {exc.strerror or exc}")
    st.stop()

mtime = report_md.stat().st_mtime
st.caption(f"`{report_md}` · written {__import__('datetime').datetime.fromtimestamp(mtime):%Y-%m-%d %H:%M}")
shown: set[Path] = set()
pos = 0
for match in IMAGE.finditer(text):
    before = text[pos:match.start()]
    if before.strip():
        st.markdown(before)
    pos = match.end()
    target = match.group(2)
    figure = None if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I) else inside_report(report_dir / target)
    if figure is None:
        st.caption(f"(figure `{target}` is missing or outside the report folder)")
        continue
    shown.add(figure)
    show_figure(figure, match.group(1))
rest = text[pos:]
if rest.strip():
    st.markdown(rest)

others = sorted(p for p in report_dir.rglob("*") if p.suffix.lower() == ".png" and inside_report(p) and p.resolve() not in shown)
if others:
    with st.expander(f"Other figures in the report folder ({len(others)})"):
        for p in others:
            show_figure(p.resolve(), str(p.relative_to(report_dir)))
st.download_button("Download report.md", text, file_name="report.md", mime="text/markdown", on_click="ignore",
                   icon=":material/download:", key="report_download")
