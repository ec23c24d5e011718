"""Blender's side of tests/test_blender.py's session.

Run as `blender -b --factory-startup --python THIS -- WORKDIR` (or `python
THIS -- WORKDIR` with Blender as a module, pip's bpy).

Installs the add-on from WORKDIR/gdc_restore.zip (a legacy add-on before
4.2, an extension from 4.2 on), builds a lit plane with a
Displacement material and a Displace modifier on WORKDIR/height.png, renders
it, runs both operators and every bad input, and writes WORKDIR/results.json
(the test reads it; reports come as the operators' RuntimeError text and as
the `Info:` lines Blender prints between the `@@case NAME` markers). Blender's
Python has no numpy here: pixels go out as raw float32 (array module).
"""

import array
import json
import os
import sys
import time

import bpy

WORKDIR = sys.argv[sys.argv.index("--") + 1]
RESULTS = {"cases": {}, "seconds": {}}
RENDER_SIDE = 128
RENDER_SAMPLES = 16
INTERPOLATION = "Linear"


def path(name):
  return os.path.join(WORKDIR, name)


def mark(text):
  print(f"@@{text}", flush=True)


def timed(name, fn, *args, **kwargs):
  start = time.perf_counter()
  try:
    return fn(*args, **kwargs)
  finally:
    RESULTS["seconds"][name] = round(time.perf_counter() - start, 2)


def run_operator(case, operator, **kwargs):
  """Runs a gdc operator; records its result and its error text (bpy.ops raises on ERROR)."""
  mark(f"case {case}")
  try:
    result, error = sorted(timed(case, operator, **kwargs)), None
  except RuntimeError as e:
    result, error = ["CANCELLED"], str(e)
  sys.stdout.flush()
  mark(f"end {case}")
  RESULTS["cases"][case] = {"result": result, "error": error}
  return result


# ----------------------------------------------------------------------------
# A serialization of what the operators may touch: compared as bytes


def _value(value):
  if isinstance(value, bpy.types.ID):
    return f"ID:{value.name}"
  if isinstance(value, bpy.types.bpy_struct):
    return None  # nested structs: their owners' own properties are listed
  if hasattr(value, "__len__") and not isinstance(value, str):
    return [_value(v) for v in value]
  return value


def _properties(struct):
  return {p.identifier: _value(getattr(struct, p.identifier))
          for p in struct.bl_rna.properties
          if p.identifier != "rna_type" and p.type != "COLLECTION"}


def snapshot(obj):
  """JSON of obj's modifiers, its materials' nodes, sockets and links, all images and textures."""
  for image in bpy.data.images:
    image.size[:]  # loads its pixels: has_data is Blender's cache, not a change
  materials = {}
  for slot in obj.material_slots:
    tree = slot.material.node_tree
    materials[slot.material.name] = {
        "nodes": {node.name: {"properties": _properties(node),
                              "inputs": [_properties(s) for s in node.inputs],
                              "outputs": [_properties(s) for s in node.outputs]}
                  for node in tree.nodes},
        "links": sorted([link.from_node.name, link.from_socket.identifier, link.to_node.name,
                         link.to_socket.identifier, link.is_muted] for link in tree.links)}
  return json.dumps({
      "modifiers": [_properties(m) for m in obj.modifiers],
      "materials": materials,
      "images": {i.name: _properties(i) for i in bpy.data.images},
      "textures": {t.name: _properties(t) for t in bpy.data.textures},
      "objects": sorted(o.name for o in bpy.data.objects),
  }, sort_keys=True, default=str)


# ----------------------------------------------------------------------------
# The scene


def setup_scene():
  scene = bpy.context.scene
  for obj in list(bpy.data.objects):
    bpy.data.objects.remove(obj)
  scene.render.engine = "CYCLES"
  scene.cycles.device = "CPU"
  scene.cycles.samples = RENDER_SAMPLES
  scene.cycles.seed = 0
  scene.cycles.use_denoising = False
  scene.cycles.max_bounces = 0  # direct light only: little noise at a few samples
  scene.render.resolution_x = scene.render.resolution_y = RENDER_SIDE
  scene.render.resolution_percentage = 100
  scene.render.image_settings.file_format = "OPEN_EXR"
  scene.render.image_settings.color_depth = "32"
  scene.view_settings.view_transform = "Standard"
  scene.render.threads_mode = "FIXED"
  scene.render.threads = 2
  camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
  camera.data.type = "ORTHO"
  camera.data.ortho_scale = 2.0
  camera.location = (0.0, 0.0, 5.0)
  scene.collection.objects.link(camera)
  scene.camera = camera
  sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
  sun.data.energy = 4.0
  sun.data.angle = 0.0  # hard light: no soft-shadow noise
  sun.rotation_euler = (0.0, 1.35, 0.0)  # grazing, from +x: lights the slope along x
  scene.collection.objects.link(sun)
  scene.world = bpy.data.worlds.new("World")
  scene.world.color = (0.0, 0.0, 0.0)


def displaced_plane(name, image, modifier=True, strength=0.4):
  """A 128x128 grid (2 m) with a Displacement material (bump) and a Displace modifier on image."""
  bpy.ops.mesh.primitive_grid_add(x_subdivisions=128, y_subdivisions=128, size=2.0)
  obj = bpy.context.active_object
  obj.name = name
  bpy.ops.object.shade_smooth()
  material = bpy.data.materials.new(name)
  material.use_nodes = True
  if bpy.app.version >= (4, 1, 0):  # moved out of Cycles' settings in 4.1
    material.displacement_method = "BUMP"
  else:
    material.cycles.displacement_method = "BUMP"
  obj.data.materials.append(material)
  tree = material.node_tree
  node = tree.nodes.new("ShaderNodeTexImage")
  node.name = "Height map"
  node.image = image
  node.interpolation = INTERPOLATION
  reroute = tree.nodes.new("NodeReroute")
  displacement = tree.nodes.new("ShaderNodeDisplacement")
  displacement.inputs["Scale"].default_value = strength
  tree.links.new(node.outputs["Color"], reroute.inputs[0])
  tree.links.new(reroute.outputs[0], displacement.inputs["Height"])
  tree.links.new(displacement.outputs[0], tree.nodes["Material Output"].inputs["Displacement"])
  if modifier:
    texture = bpy.data.textures.new(name, "IMAGE")
    texture.image = image
    texture.extension = "EXTEND"
    displace = obj.modifiers.new("Displace", "DISPLACE")
    displace.texture = texture
    displace.texture_coords = "UV"
    displace.mid_level = 0.0
    displace.strength = strength
  return obj


def load(name, colorspace="Non-Color"):
  image = bpy.data.images.load(path(name))
  image.colorspace_settings.name = colorspace
  return image


def render(name):
  bpy.context.scene.render.filepath = path(name)
  timed(f"render {name}", bpy.ops.render.render, write_still=True)


def dump_pixels(image, name):
  """image's pixels as raw float32 RGBA, rows bottom-up (Blender's order)."""
  with open(path(name), "wb") as f:
    array.array("f", image.pixels[:]).tofile(f)
  RESULTS[name] = {"size": list(image.size), "image": image.name,
                   "file": bpy.path.abspath(image.filepath),
                   "colorspace": image.colorspace_settings.name}


def hide_all_but(obj):
  for other in bpy.data.objects:
    if other.type == "MESH":
      other.hide_render = other is not obj


def select_only(obj):
  for other in bpy.context.view_layer.objects:
    other.select_set(other is obj)
  bpy.context.view_layer.objects.active = obj


def bad_input(case, obj, **kwargs):
  """Runs the restore on obj, expecting a refusal: records whether nothing changed."""
  select_only(obj)
  before, files = snapshot(obj), sorted(os.listdir(WORKDIR))
  run_operator(case, bpy.ops.gdc.restore_height_maps, **kwargs)
  after = snapshot(obj)
  RESULTS["cases"][case]["unchanged"] = after == before
  if after != before:  # for the failure's message: the first difference
    at = next(i for i, (a, b) in enumerate(zip(before, after)) if a != b)
    RESULTS["cases"][case]["difference"] = [before[max(0, at - 150):at + 80],
                                            after[max(0, at - 150):at + 80]]
  RESULTS["cases"][case]["new_files"] = sorted(set(os.listdir(WORKDIR)) - set(files))


def main():
  prefs = bpy.context.preferences
  RESULTS["blender"] = bpy.app.version_string
  if bpy.app.version >= (4, 2, 0):  # an extension, from the same zip
    timed("install", bpy.ops.extensions.package_install_files, filepath=path("gdc_restore.zip"),
          repo="user_default", enable_on_install=True)
    module = "bl_ext.user_default.gdc_restore"
  else:  # a legacy add-on
    timed("install", bpy.ops.preferences.addon_install, filepath=path("gdc_restore.zip"))
    module = "gdc_restore"
    bpy.ops.preferences.addon_enable(module=module)
  RESULTS["module"] = module
  addon = prefs.addons[module].preferences
  setup_scene()

  # Restore a plane's height maps: the node and the modifier share one 8-bit PNG.
  height = load("height.png")
  plane = displaced_plane("Terrain", height)
  hide_all_but(plane)
  render("before.exr")
  select_only(plane)
  run_operator("restore", bpy.ops.gdc.restore_height_maps, directory=WORKDIR)
  node = plane.active_material.node_tree.nodes["Height map"]
  RESULTS["swapped"] = {"node": node.image.name, "modifier": plane.modifiers[0].texture.image.name,
                        "original_kept": height.name in bpy.data.images,
                        "original_fake_user": height.use_fake_user,
                        "gdc_source": node.image.get("gdc_source")}
  dump_pixels(node.image, "swapped.f32")
  render("after.exr")
  run_operator("restore again", bpy.ops.gdc.restore_height_maps, directory=WORKDIR)

  # Import a height map as a restored terrain.
  select_only(plane)
  run_operator("import", bpy.ops.gdc.import_restored_terrain, filepath=path("import.png"),
               size=3.0, strength=0.5, resolution=32, output_folder=WORKDIR)
  terrain = bpy.context.active_object
  evaluated = terrain.evaluated_get(bpy.context.evaluated_depsgraph_get()).to_mesh()
  zs = [v.co.z for v in evaluated.vertices]
  xs, ys = [v.co.x for v in evaluated.vertices], [v.co.y for v in evaluated.vertices]
  displace = terrain.modifiers[0]
  RESULTS["terrain"] = {
      "name": terrain.name, "vertices": len(zs), "z": [min(zs), max(zs)],
      "x": [min(xs), max(xs)], "y": [min(ys), max(ys)], "modifier": displace.type,
      "strength": displace.strength, "image": displace.texture.image.name,
      "colorspace": displace.texture.image.colorspace_settings.name}
  dump_pixels(displace.texture.image, "imported.f32")

  # Bad inputs: each is reported and changes nothing.
  packed = load("height.png")
  packed.pack()
  packed_plane = displaced_plane("Packed", packed, modifier=False)
  bad_input("packed", packed_plane, directory=WORKDIR)
  missing = load("height.png")
  missing.filepath = path("no_such_height.png")
  bad_input("missing file", displaced_plane("Missing", missing, modifier=False),
            directory=WORKDIR)
  generated = bpy.data.images.new("Painted", 64, 64)
  bad_input("no file", displaced_plane("Generated", generated, modifier=False),
            directory=WORKDIR)
  restored = bpy.data.images.load(path("height_gdc.exr"), check_existing=True)
  bad_input("float", displaced_plane("Float", restored, modifier=False), directory=WORKDIR)
  # A good image in the material and a colour one in the modifier: no half swap.
  mixed = displaced_plane("Mixed", load("second.png"))
  mixed.modifiers[0].texture.image = load("colour.png")
  bad_input("colour", mixed, directory=WORKDIR)
  bad_input("read-only folder", displaced_plane("Read-only", load("height.png"), modifier=False),
            directory=os.environ["GDC_TEST_READ_ONLY"])
  source = displaced_plane("Library source", load("height.png"), modifier=False)
  bpy.data.libraries.write(path("library.blend"), {source.active_material})
  bpy.data.objects.remove(source)
  with bpy.data.libraries.load(path("library.blend"), link=True) as (_, linked):
    linked.materials = ["Library source"]
  library_plane = displaced_plane("Linked", load("height.png"), modifier=False)
  library_plane.material_slots[0].material = linked.materials[0]
  bad_input("linked material", library_plane, directory=WORKDIR)
  addon.gdc_path = path("no_such_gdc")
  bad_input("missing gdc", mixed, directory=WORKDIR)
  addon.gdc_path = path("failing_gdc")
  bad_input("failing gdc", packed_plane, directory=WORKDIR, copy_packed=True)
  addon.gdc_path = ""

  # The offer for packed images: restore a copy.
  select_only(packed_plane)
  run_operator("packed copy", bpy.ops.gdc.restore_height_maps, directory=WORKDIR,
               copy_packed=True)
  node = packed_plane.active_material.node_tree.nodes["Height map"]
  RESULTS["packed"] = {"image": node.image.name, "still_packed": packed.packed_file is not None}

  with open(path("results.json"), "w") as f:
    json.dump(RESULTS, f, indent=1)


main()
