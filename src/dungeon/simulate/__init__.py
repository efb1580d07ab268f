"""A synthetic building over days that writes both survey apps' real formats."""
