"""Layer 2, answering a text prompt from a trained field: the query engine (decoding geodesics, scoring
them against phrases), a splat's Gaussians decoded and scored per Gaussian (`gaussians`, through their
`codebook`) and the Gaussian query path (`composited`: a view's relevancy at the cost of one render).
Imports `core` and `stages`."""
