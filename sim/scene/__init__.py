"""The scene layer: highway-env wrapper, lane map, ego routes, vehicle boxes, plane geometry."""
