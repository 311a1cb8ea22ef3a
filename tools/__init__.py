"""Development tools that run from a checkout and never ship in the wheel."""
