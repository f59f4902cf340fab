"""Evaluation: database/query splits, AR@N and max F1, the Scan Context baseline, reports."""
