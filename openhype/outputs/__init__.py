"""Layer 3, what is made from trained runs: the metric protocols, evaluation (rendered and 3D), export,
pictures, a point's hierarchy walk and the viewer. Imports the layers below."""
