"""deepcad_lit.data"""
