"""The one task layer: every long job (train, attack, defend, measure, evaluate) as a task, declarative specs that
expand into tasks, the runner over one content-addressed store, inline / local-pool / Ray backends, and reports."""
