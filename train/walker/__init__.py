"""Chapter 4: the simplest walker's controllers, experiments, gain-map search and SMNF tuning."""
