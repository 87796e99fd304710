"""Surface sampling and resampling: level sets, surface particles, the conservative split/merge, k laws, the surface stage."""
