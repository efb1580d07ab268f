"""Error statistics (the paper's Table 1), reports, and benchmark protocols on public data."""
