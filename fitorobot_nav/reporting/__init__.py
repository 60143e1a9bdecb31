"""Reporting: figures and tables from experiment artefacts (matplotlib, Agg backend)."""
