"""Reporting an evaluation from its logs: results, statistics, tables, the paper's numbers, plots,
filmstrips and videos."""
