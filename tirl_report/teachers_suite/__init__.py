"""The teachers suite's analysis (``tirl reproduce --suite teachers``): per-run detection, calibration
and benefit (``metrics``), the advice models' leaderboard (``leaderboard``) and its charts (``figures``,
shared with the dashboard). The report that puts them together is ``tirl_report.teachers_report``
(it reads the registry, which reads these modules). Reads the store only; no engine, no Streamlit."""
