# A whole 3-D scene: published on dynav/agent/{id}/scene.
Marker[] markers
