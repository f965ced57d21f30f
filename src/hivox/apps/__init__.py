"""The applications of the paper's section 3 built on the grid: solid fill
(``fill``), boolean operators and resampling (``ops``), collision (``collide``),
distance fields (``distance``) and shape repair (``repair``)."""
