"""The control stack over the drivers: IK, the safety layer, the stack, the action adapter, jog
and the robot check."""
