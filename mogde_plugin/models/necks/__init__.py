"""mogde_plugin.models.necks."""
