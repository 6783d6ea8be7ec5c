"""The task world without MuJoCo: frames, markers, objects, tasks, camera rigs, workspace."""
