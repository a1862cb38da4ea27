"""method_configs"""
