# Emulator truth: a Katana 450 with random errors of the same size as the paper's Table 2
# (each deviation from nominal: Table 2's magnitude times U(0.5, 1.5), random sign; numpy seed 7).
# Parameters are absolute values in the paper's names (degrees, mm); unnamed ones are nominal.
name: random-seed7
serial: 450700
parameters:
  alpha0: 0.0
  theta1: 0.07782
  alpha1: 90.06401
  theta2: -0.03187
  alpha2: 0.00396
  a2: 189.99611
  theta3: -0.04577
  beta2: -0.00163
  alpha3: 0.00662
  a3: 138.98995
  theta4: 0.09586
  beta3: 0.00168
  alpha4: -89.98511
  theta5: 0.08655
  d5: 147.30223
  alpha5: 89.98368
  d6: 199.99899
backlash:
  enabled: false
  deg: [0.03, 0.05, 0.05, 0.04, 0.03]  # full play per joint
deflection:
  enabled: false
  tool_mass_kg: 0.5
  compliance_deg_per_nm: [0.0, 0.004, 0.006, 0.008, 0.0]
