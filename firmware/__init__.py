# Host side only: makes this directory the package `cohaptics.firmware` of a
# host install (pyproject.toml maps it), so a wheel carries main.py for
# `cohaptics flash`. Never deployed to a board.
