"""Experiments: the paper's protocol (Table IV), metrics, ablations, reports, parallel runs."""
