"""Language-network models (Lang-UNet) and the grid they see the scene on."""
