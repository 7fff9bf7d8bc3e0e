"""The domain core: recipes and cell configs, geometry, the backend protocol, the cycle plan, spiral
search, servo geometry, crops, dataset and workspace storage, servo state and the drift rule.

No torch, no py_trees, no simulator and no robot SDK: every other package builds on this one."""
