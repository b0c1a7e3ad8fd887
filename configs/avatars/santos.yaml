# Santos: the seed's average male soldier (about the 50th percentile of ANSUR II men).
name: santos
sex: male
stature_m: 1.75
mass_kg: 78.0
