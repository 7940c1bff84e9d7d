"""Command-line entry: python -m cohaptics."""
import sys

from cohaptics.cli import main

sys.exit(main())
