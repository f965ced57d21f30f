"""Pictures: shaded previews of grids (``preview``), soft shadows through
the hierarchy (``shadows``), ambient occlusion (``ao``), and the one camera
model they share (``camera``)."""
