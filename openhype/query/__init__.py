"""Layer 2, answering a text prompt from a trained field: the query engine (decoding geodesics, scoring
them against phrases), the traversal on a splat's Gaussians and the composited path (a view's relevancy
at the cost of one render). Imports `core` and `stages`."""
