"""mogde_plugin.models.layers."""
