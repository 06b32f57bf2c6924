"""Figures and report.md of a campaign (placeholder until written)."""


def write_report(records, out_dir, spec):
    return {"report": None}
