"""Report: the reproduction report (``<store>/report/report.md``, written by ``tirl reproduce``) with a
table of contents, each claim's figures shown under the claim, verdict marks drawn with the app's
own icon font (no emoji font needed), and figure links that open the figure (``/report?figure=``)."""

from __future__ import annotations

import datetime
import os
import re
from pathlib import Path
from urllib.parse import quote

import streamlit as st

import tirl_logging.layout as L
from tirl_logging.errors import StoreError
from dashboard import data

IMAGE = re.compile(r"!\[([^\]]*)\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
LINK = re.compile(r"(?<!!)\[([^\]]*)\]\(\s*<?([^)\s>#][^)\s>]*)>?\s*\)")
ANCHOR = re.compile(r'^\s*<a\s+id="([^"]+)"\s*>\s*</a>\s*$')
HEADING = re.compile(r"^(#{1,4})\s+(.*?)\s*#*\s*$")
FIGURES_LINE = re.compile(r"^Figures:\s")
FIGURE_SUFFIXES = {".png", ".svg", ".jpg", ".jpeg", ".gif", ".webp"}
REPORT_MAX_BYTES = 16 << 20   # report.md is ~100 KB; a figure a few MB
FIGURE_MAX_BYTES = 64 << 20
# Verdict marks as the app's Material icons and a word: Debian's Chromium has no emoji font.
MARKS = {"✅": ":green[:material/check_circle: **yes**]", "❌": ":red[:material/cancel: **no**]",
         "◐": ":orange[:material/contrast: **partly**]"}

st.title("Report")
root = Path(data.store_root())
report_dir = root / "report"
report_md = report_dir / "report.md"


def inside_report(target: Path) -> Path | None:
    """The figure file if it is a regular file inside the report folder, reached without a symlink
    (the store's rule for every file it opens), else None."""
    try:
        L.check_file(root, target)
    except StoreError:
        return None
    if not target.resolve().is_relative_to(report_dir.resolve()) or target.suffix.lower() not in FIGURE_SUFFIXES:
        return None
    return target


def figure_of(target: str) -> Path | None:
    if re.match(r"^[a-z][a-z0-9+.-]*:", target, re.I):    # a URL: not a file of the report
        return None
    return inside_report(report_dir / target)


def show_figure(path: Path, caption: str) -> None:
    """The figure, as its SVG twin when the report wrote one (``save_chart`` writes both): an SVG goes
    to the page as it is, a PNG wider than the page is decoded, resized and re-encoded by Streamlit
    on every visit (~1 s a figure, the view's first picture waited for all of them)."""
    vector = inside_report(path.with_suffix(".svg"))
    path = vector if vector is not None else path
    try:
        raw = L.read_in_store(root, path, FIGURE_MAX_BYTES)
    except StoreError as exc:
        st.caption(f"(figure {data.md_escape(path.name)} unreadable: {data.md_escape(exc)})")
        return
    if path.suffix.lower() == ".svg":
        st.image(raw.decode("utf-8", errors="replace"), caption=data.md_escape(caption or path.name))
    else:
        st.image(raw, caption=data.md_escape(caption or path.name))


def literal_images(markdown: str) -> str:
    """Markdown of the report with no image syntax left: figures are shown by ``show_figure`` only
    (a reference-style image would make the browser fetch any URL)."""
    return markdown.replace("![", "!\\[")


def figure_link(target: str) -> str:
    return f"/report?figure={quote(target)}"


def readable(text: str) -> str:
    """Marks as icons and words; links to the report's figures open them in this view."""
    for mark, shown in MARKS.items():
        text = text.replace(mark, shown)

    def relink(m: re.Match) -> str:
        label, target = m.group(1), m.group(2)
        return f"[{label}]({figure_link(target)})" if figure_of(target) is not None else m.group(0)
    return literal_images(LINK.sub(relink, text))


def slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-") or "section"


if not os.path.lexists(report_md):
    st.info(f"No report in `{report_dir}` yet. Make it with\n\n"
            f"```bash\ntirl reproduce --quick --out {root}\n```\n\n"
            "(`--quick`: 3 seeds, sparsities 0, 0.6, 1.0; without it the paper's full grid, 20 seeds). It runs Exp 1–4, "
            "the no-teacher baseline and the readings into this store, then writes `report/report.md` and its figures.",
            icon=":material/article:")
    st.stop()

# ----------------------------------------------------------------------------- one figure (a figure link)
asked = st.query_params.get("figure")
if asked:
    figure = figure_of(asked)
    st.page_link("views/report.py", label="← the whole report", icon=":material/article:")
    if figure is None:
        st.warning(f"{data.md_escape(asked)} is not a figure of the report (missing, or outside the report folder).")
    else:
        show_figure(figure, figure.name)
        st.download_button(f"Download {figure.name}", L.read_in_store(root, figure, FIGURE_MAX_BYTES), file_name=figure.name,
                           on_click="ignore", icon=":material/download:", key="report_figure_download")
    st.stop()

try:
    mtime = L.check_file(root, report_md).st_mtime
    text = L.read_in_store(root, report_md, REPORT_MAX_BYTES).decode("utf-8", errors="replace")
except StoreError as exc:
    st.error(f"Could not read the report: {data.md_escape(exc)}", icon=":material/error:")
    st.stop()

# ----------------------------------------------------------------------------- blocks: headings, text, figures
blocks: list[tuple] = []       # ("heading", level, text, anchor) | ("text", md) | ("figures", [(target, caption)])
pending_anchor, buffer, used = None, [], set()


def flush() -> None:
    if "".join(buffer).strip():
        blocks.append(("text", "\n".join(buffer)))
    buffer.clear()


for line in text.splitlines():
    anchor = ANCHOR.match(line)
    if anchor:                  # the report's own anchor: given to the heading that follows
        pending_anchor = anchor.group(1)
        continue
    heading = HEADING.match(line)
    if heading:
        flush()
        name = pending_anchor or slug(heading.group(2))
        while name in used:
            name += "-"
        used.add(name)
        blocks.append(("heading", len(heading.group(1)), heading.group(2), name))
        pending_anchor = None
        continue
    if FIGURES_LINE.match(line):  # a claim's figures: drawn right here, under the claim
        flush()
        targets = [t for _, t in LINK.findall(line) if t.lower().endswith(".png")]
        blocks.append(("figures", [(t, Path(t).stem) for t in targets]))
        continue
    images = IMAGE.findall(line)
    if images and not IMAGE.sub("", line).strip():
        flush()
        blocks.append(("figures", [(t, alt) for alt, t in images]))
        continue
    buffer.append(line)
flush()

st.caption(f"{data.md_escape(report_md)} · written {datetime.datetime.fromtimestamp(mtime):%Y-%m-%d %H:%M}")
with st.expander("Contents", expanded=True):
    toc = []
    for b in blocks:
        if b[0] == "heading" and b[1] in (2, 3):
            toc.append(("  " if b[1] == 3 else "") + f"- [{data.md_escape(b[2])}](#{b[3]})")
    st.markdown("\n".join(toc) if toc else "(no sections)")

shown: set[Path] = set()
first_claim_of: dict[Path, str] = {}
current = ""
for b in blocks:
    if b[0] == "heading":
        _, level, title, anchor = b
        current = title
        if level == 1:
            st.header(title, anchor=anchor)
        elif level == 2:
            st.header(title, anchor=anchor, divider="gray")
        elif level == 3:
            st.subheader(title, anchor=anchor)
        else:
            st.markdown(f"**{title}**")
    elif b[0] == "text":
        st.markdown(readable(b[1]))
    else:
        for target, caption in b[1]:
            figure = figure_of(target)
            if figure is None:
                st.caption(f"(figure {data.md_escape(target)} is missing or outside the report folder)")
                continue
            if figure in shown:          # shown under an earlier claim: here on demand
                with st.expander(f"Figure {caption} (also under {first_claim_of[figure]})"):
                    show_figure(figure, caption)
            else:
                show_figure(figure, caption)
                st.markdown(f"[open {figure.name}]({figure_link(target)})")
                shown.add(figure)
                first_claim_of[figure] = current.split(" — ")[0] or figure.name

others = sorted(Path(folder) / name for folder, _, names in os.walk(report_dir) for name in names
                if name.lower().endswith(".png") and inside_report(Path(folder) / name) and Path(folder) / name not in shown)
if others:
    with st.expander(f"Other figures in the report folder ({len(others)})"):
        for p in others:
            show_figure(p, str(p.relative_to(report_dir)))
st.download_button("Download report.md", text, file_name="report.md", mime="text/markdown", on_click="ignore",
                   icon=":material/download:", key="report_download")
