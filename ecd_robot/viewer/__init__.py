"""The rollout viewer (`ecd view`)."""
