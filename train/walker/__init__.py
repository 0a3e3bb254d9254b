"""Chapter 4: the simplest walker experiments (issue 6, in progress)."""
