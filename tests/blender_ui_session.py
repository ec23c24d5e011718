"""Blender's side of tests/test_blender.py's UI test.

Run as `blender --factory-startup --enable-event-simulate SCENE.blend --python
THIS -- WORKDIR` under a virtual display (xvfb-run).

Runs the operators as a click does (INVOKE_DEFAULT: modal, gdc polled on a
timer, the status bar saying which image), undoes and redoes the swap, then
the import as the file browser does (execute in a window: modal too); writes WORKDIR/ui_results.json
and WORKDIR/screenshot.png (docs/blender.png, shown in docs/usage/blender.md): an 8-bit plane and
its restored twin, the GDC sidebar open, the report in the status bar.
"""

import json
import os
import sys
import time

import bpy
import mathutils

WORKDIR = sys.argv[sys.argv.index("--") + 1]
RESULTS = {"events": []}
TIMEOUT_S = 300.0
START = time.monotonic()


def path(name):
  return os.path.join(WORKDIR, name)


def view3d():
  """A context override for the 3D viewport of the first window."""
  window = bpy.context.window_manager.windows[0]
  area = next(a for a in window.screen.areas if a.type == "VIEW_3D")
  region = next(r for r in area.regions if r.type == "WINDOW")
  return {"window": window, "screen": window.screen, "area": area, "region": region}


def terrain(name, image, x):
  bpy.ops.mesh.primitive_grid_add(x_subdivisions=256, y_subdivisions=256, size=2.0,
                                  location=(x, 0.0, 0.0))
  obj = bpy.context.active_object
  obj.name = name
  bpy.ops.object.shade_smooth()
  texture = bpy.data.textures.new(name, "IMAGE")
  texture.image = image
  texture.extension = "EXTEND"
  modifier = obj.modifiers.new("Displace", "DISPLACE")
  modifier.texture, modifier.texture_coords = texture, "UV"
  modifier.mid_level, modifier.strength = 0.0, 0.6
  return obj


def setup():
  for obj in list(bpy.data.objects):
    bpy.data.objects.remove(obj)
  png = bpy.data.images.load(path("height.png"))
  png.colorspace_settings.name = "Non-Color"
  terrain("8-bit PNG", png, -1.1)
  restored = terrain("Restored", png, 1.1)  # its own texture: only its image is swapped
  context = view3d()
  timeline = next(a for a in context["screen"].areas if a.type == "DOPESHEET_EDITOR")
  timeline.type = "INFO"  # the reports, one line per image
  space = context["area"].spaces.active
  space.shading.type = "SOLID"
  space.shading.light = "STUDIO"
  space.overlay.show_floor = space.overlay.show_axis_x = space.overlay.show_axis_y = False
  space.show_region_ui = True
  region_3d = space.region_3d
  region_3d.view_perspective = "PERSP"
  region_3d.view_location = (0.0, 0.2, 0.6)
  region_3d.view_distance = 4.0
  region_3d.view_rotation = mathutils.Euler((1.1, 0.0, 0.0)).to_quaternion()
  for other in bpy.context.view_layer.objects:
    other.select_set(other is restored)
  bpy.context.view_layer.objects.active = restored
  bpy.context.scene.gdc_restore.directory = "//"  # beside the .blend
  return restored


def steps():
  """A generator run by a timer: each yield lets Blender handle events and redraw."""
  prefs = bpy.context.preferences
  bpy.ops.preferences.addon_install(filepath=path("gdc_restore.zip"))
  bpy.ops.preferences.addon_enable(module="gdc_restore")
  prefs.view.show_splash = False
  restored = setup()
  with bpy.context.temp_override(**view3d()):
    bpy.ops.ed.undo_push(message="The scene")  # what the restore's undo step goes back to
  yield
  if bpy.app.use_event_simulate:  # click the sidebar's GDC tab (under the Item, Tool, View tabs)
    window, region = view3d()["window"], next(
        r for r in view3d()["area"].regions if r.type == "UI")
    x, y = region.x + region.width - 12, region.y + region.height - 160
    window.event_simulate(type="MOUSEMOVE", value="NOTHING", x=x, y=y)
    yield
    window.event_simulate(type="LEFTMOUSE", value="PRESS", x=x, y=y)
    window.event_simulate(type="LEFTMOUSE", value="RELEASE", x=x, y=y)
    yield
  with bpy.context.temp_override(**view3d()):
    result = bpy.ops.gdc.restore_height_maps("INVOKE_DEFAULT", directory="//")
  RESULTS["events"].append(["restore invoked", sorted(result)])
  while not restored.modifiers[0].texture.image.name.endswith("_gdc.exr"):
    yield
  RESULTS["events"].append(["restore swapped", restored.modifiers[0].texture.image.name])
  yield
  with bpy.context.temp_override(**view3d()):  # one undo step: the PNG is back; redo: the EXR
    bpy.ops.ed.undo()
    restored = bpy.data.objects["Restored"]  # undo reloads the data: the old reference is stale
    RESULTS["events"].append(["undone", restored.modifiers[0].texture.image.name])
    bpy.ops.ed.redo()
    restored = bpy.data.objects["Restored"]
    RESULTS["events"].append(["redone", restored.modifiers[0].texture.image.name])
  for _ in range(10):  # redraw with the report in the status bar
    yield
  with bpy.context.temp_override(**view3d()):
    bpy.ops.screen.screenshot(filepath=path("screenshot.png"))
  RESULTS["events"].append(["screenshot", os.path.isfile(path("screenshot.png"))])
  with bpy.context.temp_override(**view3d()):  # as the file browser calls it: execute, in a window
    result = bpy.ops.gdc.import_restored_terrain("EXEC_DEFAULT", filepath=path("import.png"),
                                                 output_folder=WORKDIR)
  RESULTS["events"].append(["import executed", sorted(result)])
  while "import" not in bpy.data.objects:
    yield
  imported = bpy.data.objects["import"].modifiers[0].texture.image.name
  RESULTS["events"].append(["import done", imported])


def main():
  runner = steps()

  def tick():
    try:
      next(runner)
    except StopIteration:
      finish(0)
      return None
    except Exception as e:  # pylint: disable=broad-except  (the test reads it)
      RESULTS["error"] = f"{type(e).__name__}: {e}"
      finish(1)
      return None
    if time.monotonic() - START > TIMEOUT_S:
      RESULTS["error"] = "timed out"
      finish(1)
      return None
    return 0.2

  bpy.app.timers.register(tick, first_interval=1.0)


def finish(status):
  RESULTS["seconds"] = round(time.monotonic() - START, 1)
  with open(path("ui_results.json"), "w") as f:
    json.dump(RESULTS, f, indent=1)
  os._exit(status)  # pylint: disable=protected-access  (wm.quit_blender asks to save)


main()
