"""MuJoCo: building and placing the task scenes, textures, rendering, success tests."""
