"""Prefect flows and the `autolabel` command line; imports autolabel and storage."""
