"""Scenario generators: :mod:`.salad` (ch. 2 skills), :mod:`.pickplace` (ch. 3 shared
workspace; the one place its coordinates live) and :mod:`.motion` (segments, noise)."""
