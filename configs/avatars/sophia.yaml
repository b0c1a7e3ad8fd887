# Sophia: female, tall, lean (seed sec. 5.13.3); about the 95th percentile of ANSUR II women.
name: sophia
sex: female
stature_m: 1.75
mass_kg: 60.0
