"""The Exudyn multibody model of HyQ: the kinematic tree, the native contact kernel, terrains, test gaits."""
