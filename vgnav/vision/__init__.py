"""Camera models, rendering and vision front-ends."""
