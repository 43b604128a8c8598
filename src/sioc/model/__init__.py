"""Model layer: bodies, joints, forces, outputs and their assembly (paper sec. II)."""
from .assembly import ConstraintRow, Kinematics, Model
from .bodies import RigidBody
from .forces import BodyTorque, JointDamping, JointTorque, PointForce
from .joints import (CustomConstraint, Fixed, Joint, Orientation, Prismatic, Revolute, Spherical,
                     Universal)
from .outputs import FrameOutput, JointOutput, Output, PointOutput
from .imported import Frame, JointLimits, ModelFileError
from .urdf import load_urdf
from .mjcf_import import load_mjcf
from . import quaternion

__all__ = ["Model", "Kinematics", "ConstraintRow", "RigidBody", "Joint", "Revolute", "Spherical",
           "Universal", "Prismatic", "Fixed", "Orientation", "CustomConstraint", "JointTorque", "BodyTorque",
           "PointForce", "JointDamping", "PointOutput", "FrameOutput", "JointOutput", "Output", "quaternion", "load_urdf", "load_mjcf", "Frame",
           "JointLimits", "ModelFileError"]
