"""DungeonAssistant: WiFi fingerprint indoor localization with LiDAR ground truth."""

__version__ = "0.1.0"
