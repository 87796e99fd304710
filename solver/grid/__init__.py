"""Grid and transfers: B-spline stencils, P2G/G2P, box walls and colliders on the grid."""
