"""Custom HTML/JS components of the dashboard (rendered with ``st.iframe`` from an HTML string)."""
