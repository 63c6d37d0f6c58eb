//! WGS84 <-> local east/north tangent plane. OWNER: engine (lead).
