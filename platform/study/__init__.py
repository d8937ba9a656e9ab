"""Studies: the demo, paired gap reports, transfer studies and their reports."""
