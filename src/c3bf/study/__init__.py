"""Monte-Carlo studies: scenario generators, barrier comparisons, sweeps and validity tables."""
