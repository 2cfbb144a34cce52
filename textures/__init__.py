"""textures package."""
