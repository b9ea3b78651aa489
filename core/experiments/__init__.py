"""The experiment grid: declarative specs, task expansion, the runner with local and Ray backends, and reports."""
