"""Posed raw datasets: what rawnerf-ingest writes and rawnerf-train reads."""
