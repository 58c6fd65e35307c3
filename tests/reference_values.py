"""Check values of the reference model, copied from the physics specification (model.md section 9).

Plateau values with omega = 628.32 rad/s, no noise, L0 = 5 m, saved random parameters
(eta_vol 0.9093, injector 24.8427 mm^2, chamber 12.7502 bar abs) and bypass A_max 157 mm^2.
Signals in the reference's units: pressures in Pa relative to the boost node, flows in m^3/s.
"""

SAVED_PARAMETERS = {"pump_eta_vol": 0.9093, "injector_area": 2.48427e-5, "chamber_pressure": 1.27502e6}

# Plateau sample times [s] at which the throttle is 0.2, 0.9 and 0.3.
PLATEAU_TIMES_S = {0.2: 10.0, 0.9: 16.0, 0.3: 25.0}

COLUMNS = (
    "p_Pump", "p_FMU", "p_Shut", "p_Combustion", "Flow_PRV", "Flow_Bypass", "Flow_Pump",
    "Flow_Engine1", "Flow_Engine2", "Flow_Engine3", "Flow_Engine4",
)  # fmt: skip

# Table A (section 9.2): healthy, per throttle level.
TABLE_A = {
    0.2: (6.7356e6, 3.1363e6, 3.0139e6, 1.3548e6, 8.4919e-7, 1.3388e-3, 2.4573e-3,
          1.1270e-3, 1.1298e-3, 1.1299e-3, 1.1313e-3),
    0.9: (6.7165e6, 6.3222e6, 5.9877e6, 1.4484e6, 8.4799e-7, 6.0003e-4, 2.4619e-3,
          1.8651e-3, 1.8656e-3, 1.8661e-3, 1.8721e-3),
    0.3: (6.7273e6, 4.3226e6, 4.1208e6, 1.3848e6, 8.4867e-7, 1.0179e-3, 2.4593e-3,
          1.4475e-3, 1.4499e-3, 1.4501e-3, 1.4531e-3),
}  # fmt: skip

# Table C (section 9.4): the parameter faults at throttle 0.2 (F4 with eta_vol = 0.80).
TABLE_C = {
    "pump_leakage": (5.7895e6, 2.8159e6, 2.7148e6, 1.3447e6, 7.881e-7, 7.800e-7, 1.0263e-3,
                     1.0248e-3, 1.0269e-3, 1.0270e-3, 1.0281e-3),
    "pump_displacement": (6.7267e6, 3.1333e6, 3.0111e6, 1.3547e6, 8.4863e-7, 9.9498e-4, 2.1150e-3,
                          1.1261e-3, 1.1288e-3, 1.1289e-3, 1.1304e-3),
    "prv_leakage": (6.7335e6, 3.1355e6, 3.0132e6, 1.3548e6, 8.4905e-5, 1.2557e-3, 2.4578e-3,
                    1.1267e-3, 1.1295e-3, 1.1296e-3, 1.1311e-3),
    "fmu_orifice": (6.7479e6, 1.9051e6, 1.8639e6, 1.3053e6, 8.4995e-7, 1.8124e-3, 2.4544e-3,
                    6.5375e-4, 6.5597e-4, 6.5599e-4, 6.5630e-4),
    "bypass_orifice": (6.7902e6, 3.1547e6, 3.0311e6, 1.3554e6, 8.5258e-7, 1.3201e-3, 2.4443e-3,
                       1.1326e-3, 1.1354e-3, 1.1355e-3, 1.1370e-3),
    "high_boost_pressure": (6.7349e6, 2.9375e6, 2.8083e6, 1.0578e6, 8.6763e-7, 1.3082e-3, 2.4593e-3,
                            1.1574e-3, 1.1604e-3, 1.1605e-3, 1.1621e-3),
}  # fmt: skip

# Table C, other throttle levels: (p_Pump, p_FMU, p_Combustion, Flow_Bypass, Flow_Pump, Flow_Engine1).
TABLE_C_OTHER_COLUMNS = ("p_Pump", "p_FMU", "p_Combustion", "Flow_Bypass", "Flow_Pump", "Flow_Engine1")
TABLE_C_OTHER = {
    ("pump_leakage", 0.9): (4.8559e6, 4.5964e6, 1.3906e6, 7.14e-7, 1.5156e-3, 1.5141e-3),
    ("pump_leakage", 0.3): (5.3563e6, 3.5601e6, 1.3667e6, 7.50e-7, 1.2533e-3, 1.2518e-3),
    ("pump_displacement", 0.9): (6.7075e6, 6.3139e6, 1.4479e6, 2.5618e-4, 2.1189e-3, 1.8637e-3),
    ("pump_displacement", 0.3): (6.7184e6, 4.3176e6, 1.3847e6, 6.7415e-4, 2.1167e-3, 1.4464e-3),
    ("prv_leakage", 0.9): (6.7143e6, 6.3202e6, 1.4483e6, 5.1718e-4, 2.4624e-3, 1.8648e-3),
    ("prv_leakage", 0.3): (6.7252e6, 4.3214e6, 1.3848e6, 9.3495e-4, 2.4598e-3, 1.4473e-3),
    ("fmu_orifice", 0.9): (6.7209e6, 5.4217e6, 1.4063e6, 7.7264e-4, 2.4608e-3, 1.6927e-3),
    ("fmu_orifice", 0.3): (6.7402e6, 2.6018e6, 1.3371e6, 1.5164e-3, 2.4562e-3, 9.4943e-4),
    ("bypass_orifice", 0.9): (6.7409e6, 6.3449e6, 1.4499e6, 5.901e-4, 2.4560e-3, 1.8692e-3),
    ("bypass_orifice", 0.3): (6.7688e6, 4.3457e6, 1.3853e6, 1.0025e-3, 2.4494e-3, 1.4531e-3),
    ("high_boost_pressure", 0.9): (6.7152e6, 6.3000e6, 1.1664e6, 5.5222e-4, 2.4640e-3, 1.9139e-3),
    ("high_boost_pressure", 0.3): (6.7263e6, 4.1888e6, 1.0883e6, 9.7901e-4, 2.4614e-3, 1.4868e-3),
}

# Section 6.3: t = 0, pump at rest, theta 0.2, saved parameters.
T0_ABSOLUTE_PRESSURES_PA = (199602.055, 199602.060, 199602.061, 199602.064)
T0_LOGGED = {
    "p_Pump": 397.9, "p_FMU": -397.9, "p_Shut": -397.9, "p_Combustion": -397.9,
    "Flow_PRV": 1.016e-7, "Flow_Pump": 9.48e-8, "Flow_Bypass": -3.2e-9,
    "Flow_Engine1": -3.40e-9, "Flow_Engine2": -3.40e-9, "Flow_Engine3": -3.40e-9, "Flow_Engine4": -3.40e-9,
}  # fmt: skip

# Section 5.3: first values of the legacy noise blocks, in rad/s, with the healthy gains.
LEGACY_N100_FIRST = (1.910699, 2.655019, 4.648611, 0.284752, -0.500665)
LEGACY_N100_501 = (0.517931, 2.012101, 5.631357, 1.119692, -3.217734)
LEGACY_N10_FIRST = (0.121526, 0.681239, -0.328416, -0.823396, -0.434685)
LEGACY_N10_50 = (0.379299, 0.245308, 0.130943)
LEGACY_SCRAMBLED_SEEDS = {12345: 809041920, 23456: 1537212416}

# Section 3: mixture density at absolute pressure [Pa] -> kg/m^3.
DENSITY = {0.101325e6: 780.086, 0.2e6: 782.067, 1.3e6: 784.325, 6.9e6: 787.509}

# Section 9.5: transient landmarks (healthy, saved parameters, no noise).
CHECK_VALVE_OPENS_S = 5.090
BYPASS_OPENS_S = 5.842
