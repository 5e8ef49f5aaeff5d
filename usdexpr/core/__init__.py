"""Pure numpy/scipy algorithms: no files, no USD, no printing."""
