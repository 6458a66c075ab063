"""robocog package."""
