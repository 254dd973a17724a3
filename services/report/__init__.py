"""Report collector: records the bus to CSV files for the run's report (tools.report)."""
