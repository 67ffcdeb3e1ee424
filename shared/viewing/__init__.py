"""Looking at runs: step views (what each primitive saw, chose and why), their Rerun logging,
the blueprint, live streaming and ``dextairity view``."""
