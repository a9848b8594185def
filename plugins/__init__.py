"""First-party plugins (installed as clasp_perception.plugins), registered through the same
entry-point groups a third-party package uses; see clasp_perception.registry."""
