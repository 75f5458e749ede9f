"""The `lfd` command and the sessions it runs (demo, eval, teach, follow, grasp), and the bus tools."""
