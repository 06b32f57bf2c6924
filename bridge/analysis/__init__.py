"""What runs leave behind, read back.

``bridge.analysis.report``
    A run's figures (the paper's Fig. 2-5 and more) and its markdown page.
``bridge.analysis.campaign``
    Many variations of one scenario, in chunks, resumable (a package: spec, draws,
    plan, chunk, execute, table, cli; its ``__init__`` re-exports the API).
``bridge.analysis.campaign_report``
    A campaign's report.md and figures, from its table.
"""
