"""The plant: the ShovelDrive FMU (FMI 2.0 co-simulation, C sources in `fmu/c/`), its build
(`fmu.build`), its one variable table (`fmu.variables`) and the Python wrapper that steps it
(`fmu.plant.ShovelPlant`). See docs/fmu.md."""
