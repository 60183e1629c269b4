"""Vehicle physics: parameters, tyres, the single-track plant, the AFI design model and the manoeuvres."""
