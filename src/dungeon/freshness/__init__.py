"""Keeping a site fresh: re-survey merge, change detection, health report, ageing study."""
