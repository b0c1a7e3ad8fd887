# Santos C: male, short, lean, V-shaped torso (seed sec. 5.13.3); about the 10th percentile.
name: santos_c
sex: male
stature_m: 1.65
mass_kg: 60.0
