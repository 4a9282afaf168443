"""mogde_plugin.models.dense_heads."""
