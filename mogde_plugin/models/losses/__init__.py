"""mogde_plugin.models.losses."""
