"""The fingerprint database: build from surveys, store in SQLite (versioned), export."""
