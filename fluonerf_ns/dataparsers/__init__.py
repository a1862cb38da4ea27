"""dataparsers"""
