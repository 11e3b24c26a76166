"""Simulated lab tests built from the engine (PFC style): each test a short script of
loading stages on one stage runner.

    registry      the test kinds (name -> module, command-line runner, options); run_test
    compression   uniaxial, triaxial, polyaxial, biaxial (stage tables)
    brazilian     the Brazilian disc between curved jaws
    direct_shear  direct shear of a jointed cylinder
    joint_normal  joint normal stiffness of a jointed cylinder
    stages        stages, end criteria, probes and the stage runner
    results       result objects and the HDF5 result file
    samples       cached cubes and boxes; discs and cylinders carved from them
    measure       strains, moduli, line fits, strength formulas
    plots         figures
    macro         the macro properties (Table 1)
    options       command-line option types and the test options
"""
