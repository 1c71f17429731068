"""(see package docs)"""
