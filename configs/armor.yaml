# Armor pieces an avatar can wear (Avatar.armor). Each adds mass to bodies (kg, at the body's
# centre of mass) and may narrow joint ranges (degrees, our sign convention; null keeps a bound).
knee_chiclets:
  description: >-
    Two armor chiclets on the back of the right upper and lower leg, one near the hip and one near
    the ankle (seed sec. 5.13.2, first experiment): right knee flexion limited to 126 deg.
  added_mass_kg: {right_thigh: 0.4, right_shank: 0.4}
  joint_range_deg: {right_knee_flexion: [null, 126.0]}
knee_chiclets_close:
  description: >-
    The same two chiclets moved close to the right knee (seed sec. 5.13.2, second experiment):
    right knee flexion limited to 75 deg.
  added_mass_kg: {right_thigh: 0.4, right_shank: 0.4}
  joint_range_deg: {right_knee_flexion: [null, 75.0]}
body_armor:
  description: >-
    Plate carrier with front and back plates on the chest (about 11 kg); the plates stiffen the
    thoracic spine, so its flexion is halved.
  added_mass_kg: {thorax_upper: 6.0, thorax_lower: 5.0}
  joint_range_deg:
    lower_thoracic_flexion: [null, 10.0]
    upper_thoracic_flexion: [null, 10.0]
