"""Build `ackermann_msgs` into this venv from its .msg files (beside this
script), with the ROS 2 Jazzy wheels' own rosidl generators and the system C
compiler, as colcon would but without CMake: there is no ackermann_msgs wheel.

The generators are called directly: rosidl_cli's entry-point lookup refuses
the wheels' duplicate entry points. Five libraries go into the venv's lib/
(the wheels' bootstrapper puts it on LD_LIBRARY_PATH) and the Python package
into site-packages. Run once per venv by the test support, under its lock;
prints `built` or fails with the compiler's error.
"""
import os
import pathlib
import shutil
import subprocess
import sys
import sysconfig
import tempfile

import numpy

PKG = "ackermann_msgs"
HERE = pathlib.Path(__file__).resolve().parent
PREFIX = pathlib.Path(sys.prefix)
LIB = PREFIX / "lib"
SITE = pathlib.Path(sysconfig.get_paths()["purelib"])
os.environ["AMENT_PREFIX_PATH"] = str(PREFIX)
if sys.prefix == sys.base_prefix:
    sys.exit(f"{sys.executable} is not a venv's: ackermann_msgs goes into a venv only")

from rosidl_generator_c.cli import GenerateC  # noqa: E402
from rosidl_generator_py.cli import GeneratePython  # noqa: E402
from rosidl_typesupport_c.cli import GenerateCTypesupport  # noqa: E402
from rosidl_typesupport_fastrtps_c.cli import GenerateFastRTPSCTypesupport  # noqa: E402
from rosidl_typesupport_introspection_c.cli import GenerateIntrospectionCTypesupport  # noqa: E402

msgs = sorted(p.name for p in (HERE / PKG / "msg").glob("*.msg"))
interfaces = [f"{HERE / PKG}:msg/{m}" for m in msgs]
include_paths = [str(PREFIX / "share")]
work = pathlib.Path(tempfile.mkdtemp(prefix="ackermann-"))
# Each generator's output under <root>/ackermann_msgs, as its #includes expect.
roots = {name: work / name for name in ("c", "ts_c", "fastrtps_c", "introspection_c", "py")}
for name, ext in (("c", GenerateC), ("ts_c", GenerateCTypesupport),
                  ("fastrtps_c", GenerateFastRTPSCTypesupport),
                  ("introspection_c", GenerateIntrospectionCTypesupport), ("py", GeneratePython)):
    ext(name).generate(PKG, interfaces, include_paths, roots[name] / PKG)

includes = [f"-I{roots['c']}", f"-I{roots['fastrtps_c']}", f"-I{roots['introspection_c']}", f"-I{sysconfig.get_paths()['include']}",
            f"-I{PREFIX / 'include'}", f"-I{numpy.get_include()}"]
includes += [f"-I{d}" for d in sorted((PREFIX / "include").iterdir()) if d.is_dir()]
deps_c = ["-lstd_msgs__rosidl_generator_c", "-lbuiltin_interfaces__rosidl_generator_c",
          "-lrosidl_runtime_c", "-lrcutils"]


def cc(out, sources, libs, cxx=False):
    name = f"lib{out}.so" if not out.endswith(".so") else out
    dest = LIB / name if not out.endswith(".so") else out
    cmd = ["g++" if cxx else "gcc", "-shared", "-fPIC", "-O1", "-w", f"-Wl,-soname,{pathlib.Path(dest).name}",
           "-o", str(dest), *map(str, sources), *includes, f"-L{LIB}", *libs]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"{' '.join(cmd)}\n{r.stderr}")


def srcs(root, *patterns):
    return sorted(p for pat in patterns for p in (root / PKG).rglob(pat))


cc(f"{PKG}__rosidl_generator_c", srcs(roots["c"], "*.c"), deps_c)
cc(f"{PKG}__rosidl_typesupport_fastrtps_c", srcs(roots["fastrtps_c"], "*.cpp"),
   [f"-l{PKG}__rosidl_generator_c", "-lstd_msgs__rosidl_typesupport_fastrtps_c",
    "-lbuiltin_interfaces__rosidl_typesupport_fastrtps_c", "-lrosidl_typesupport_fastrtps_c",
    "-lfastcdr", *deps_c], cxx=True)
# Fast DDS registers each type's TypeObject from the introspection type support.
cc(f"{PKG}__rosidl_typesupport_introspection_c", srcs(roots["introspection_c"], "*.c"),
   [f"-l{PKG}__rosidl_generator_c", "-lstd_msgs__rosidl_typesupport_introspection_c",
    "-lbuiltin_interfaces__rosidl_typesupport_introspection_c", *deps_c])
cc(f"{PKG}__rosidl_typesupport_c", srcs(roots["ts_c"], "*.cpp"),
   [f"-l{PKG}__rosidl_generator_c", "-lrosidl_typesupport_c", "-lrcpputils", *deps_c], cxx=True)
cc(f"{PKG}__rosidl_generator_py", srcs(roots["py"], "*_s.c"),
   [f"-l{PKG}__rosidl_generator_c", f"-l{PKG}__rosidl_typesupport_c",
    "-lstd_msgs__rosidl_generator_py", "-lbuiltin_interfaces__rosidl_generator_py", *deps_c])

suffix = sysconfig.get_config_var("EXT_SUFFIX")
# The extension rclpy imports (rosidl_generator_py.import_type_support):
# the C type support, which finds the Fast DDS one by name at run time.
ep = roots["py"] / PKG / "_ackermann_msgs_s.ep.rosidl_typesupport_c.c"
cc(str(roots["py"] / PKG / f"{PKG}_s__rosidl_typesupport_c{suffix}"), [ep],
   [f"-l{PKG}__rosidl_generator_py", f"-l{PKG}__rosidl_typesupport_c", f"-l{PKG}__rosidl_generator_c",
    "-lrosidl_runtime_c", "-lrcutils"])
# Into site-packages only once everything compiled.
pkg = SITE / PKG
shutil.rmtree(pkg, ignore_errors=True)
shutil.copytree(roots["py"] / PKG, pkg, ignore=shutil.ignore_patterns("*.c", "tmp"))
(pkg / "__init__.py").touch()
shutil.rmtree(work, ignore_errors=True)
# A fresh interpreter (the wheels' bootstrapper sets the library path) loads
# the type support as rclpy will; a package that cannot is taken out again,
# so that the test support never takes a broken one as built.
probe = ("from ackermann_msgs.msg import AckermannDriveStamped as M; "
         "type(M).__import_type_support__(); assert M._TYPE_SUPPORT is not None")
r = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, cwd="/")
if r.returncode != 0:
    shutil.rmtree(pkg, ignore_errors=True)
    sys.exit(f"the built ackermann_msgs does not load:\n{r.stderr}")
print("built")
