"""The circuit as an FMI 2.0 Co-Simulation FMU (docs/model.md section 12): `fuelsim fmu`."""
