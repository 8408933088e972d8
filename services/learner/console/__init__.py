"""The web teacher console (thesis fig. 4.5): a bus client that serves one page."""
