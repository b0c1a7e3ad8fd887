"""The world: the digital human, its rifle, the ground, contact mechanics and the tasks."""
