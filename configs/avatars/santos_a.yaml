# Santos A: male, tall, heavy, H-shaped torso (seed sec. 5.13.3); about the 95th percentile.
name: santos_a
sex: male
stature_m: 1.88
mass_kg: 102.0
