"""Host-side simulation: plant, sensors, closed-loop runner, metrics and plots."""
