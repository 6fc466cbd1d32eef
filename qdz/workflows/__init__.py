"""What users run: solve a spec and write it, sweeps into gait libraries, the paper reproduction,
benchmarks, and process-wide runtime settings.  The only layer that orchestrates the others."""
