"""``python -m tirl_logging > docs/schema.md``: the store schema as markdown."""

from .schema import render_markdown

print(render_markdown(), end="")
