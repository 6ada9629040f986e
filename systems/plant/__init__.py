"""The simulated arm (DESIGN §1, §2, §10): parameters and URDF, the MultibodyPlant, friction and disturbance, encoders, injected faults, torque limits."""
