"""astro-teleop."""
