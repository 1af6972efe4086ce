"""Video: frame I/O, landmark tracks through a clip, and sequence alignment (thesis chapter 4)."""
