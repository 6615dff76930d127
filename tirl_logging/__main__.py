"""``python -m tirl_logging > docs/schema.md``: the store schema as markdown."""

from .schema_doc import render_markdown

print(render_markdown(), end="")
