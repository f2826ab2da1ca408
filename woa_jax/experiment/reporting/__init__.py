"""The run's report: tables, records and report.md (`report`) and figures (`plots`)."""
