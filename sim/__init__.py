"""SAPIEN simulation of the two-camera PCB fixture, behind the cell backend protocol."""
