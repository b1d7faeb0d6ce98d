"""Adapters to files and formats: safe writing, configuration, job and profile files, the CAN
frame model, MCAP records, raw CAN logs, figures and the report page."""
