"""facecloning hardware gateway: relays actuation poses to the animatronic head over Modbus TCP."""
