"""The digital human: anthropometry, skeleton, avatars, rifle and the MJCF builder."""
