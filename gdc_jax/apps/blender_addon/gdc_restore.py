"""GDC: restore 8-bit height maps in Blender (a Blender add-on of gdc_jax).

`gdc blender-addon -o FILE` writes this file as a single-file add-on (.py)
or as a zip that installs both as a legacy add-on (Blender 3.4+) and as an
extension (4.2+, with blender_manifest.toml). It runs in Blender's own
Python and imports nothing of gdc_jax: each image is restored by the `gdc`
command in a subprocess (`gdc restore IN -o OUT.exr --units fraction`), so
the restored EXR holds 0..1 of the input's full scale, as Blender reads the
8-bit PNG, and drops in at the same displacement strength.

Operators:
  * gdc.restore_height_maps: the active object's height maps, i.e. the Image
    Texture nodes upstream of a Displacement or Bump node's Height input
    (through reroutes and any other node but groups, not through vector
    inputs), and the image textures of its Displace modifiers. Each restores
    to <stem>_gdc.exr in the chosen folder (default: beside the .blend, else
    beside the image's file), loaded as Non-Color and swapped in; the
    original image keeps a fake user. One undo step.
  * gdc.import_restored_terrain: a height map file as a grid plane with a
    Displace modifier on its restored EXR.

Bad input (a packed or unsaved image, a float image, a colour image, a
missing or failing gdc, a read-only folder) is reported and changes nothing:
the swap happens only after every image restored.
"""

bl_info = {
    "name": "GDC: restore 8-bit height maps",
    "author": "The gdc_jax authors",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "3D Viewport > Sidebar > GDC; Object menu; File > Import",
    "description": "Restores the 8-bit height maps of displacement, bump and Displace modifiers "
                   "into float EXRs without terraces (runs the gdc command of gdc_jax)",
    "category": "Object",
}

import os
import shutil
import subprocess
import sys
import tempfile
import traceback

import bmesh
import bpy
from bpy.props import BoolProperty, FloatProperty, IntProperty, PointerProperty, StringProperty
from bpy_extras.io_utils import ImportHelper

# The gdc command that wrote this file (`gdc blender-addon` fills it in); the default of the
# preference, before the PATH.
GDC_WRITTEN_BY = ""

SUFFIX = "_gdc.exr"
FLOAT_FORMATS = {"OPEN_EXR", "OPEN_EXR_MULTILAYER", "HDR"}
FLOAT_EXTENSIONS = (".exr", ".hdr")
HEIGHT_NODES = {"ShaderNodeDisplacement", "ShaderNodeBump"}
# Packed bytes are written under their format's extension, which is how gdc reads them.
FORMAT_EXTENSIONS = {"PNG": ".png", "JPEG": ".jpg", "TIFF": ".tif", "BMP": ".bmp"}
POLL_SECONDS = 0.2


class Refusal(Exception):
  """Bad input or a failed restore: reported as one ERROR line; nothing was changed."""


# ----------------------------------------------------------------------------
# The gdc command


def _candidates():
  """Where gdc may be, in order: the one that wrote the add-on, the PATH, pip's user folders."""
  yield GDC_WRITTEN_BY
  yield shutil.which("gdc")
  home = os.path.expanduser("~")
  yield os.path.join(home, ".local", "bin", "gdc")
  if sys.platform == "win32":
    yield os.path.join(os.environ.get("APPDATA", home), "Python", "Scripts", "gdc.exe")


def _runnable(path):
  return bool(path) and os.path.isfile(path) and os.access(path, os.X_OK)


def find_gdc(setting):
  """The gdc to run: the preference's path if set, else the first runnable candidate.

  Raises:
    Refusal: none found, or the preference names no runnable file.
  """
  if setting:
    path = bpy.path.abspath(setting)
    if _runnable(path):
      return path
    raise Refusal(f"gdc not found at '{path}': set the gdc command's path in "
                  "Preferences > Add-ons > GDC (pip install gdc_jax installs it)")
  for path in _candidates():
    if _runnable(path):
      return path
  raise Refusal("gdc not found (not on the PATH, nor where `gdc blender-addon` ran): "
                "pip install gdc_jax, then set the gdc command's path in "
                "Preferences > Add-ons > GDC")


def _environment():
  """Blender's environment without its Python settings, which are not gdc's Python."""
  return {k: v for k, v in os.environ.items() if k not in ("PYTHONHOME", "PYTHONPATH")}


def _gdc_message(stderr, returncode):
  """gdc's one-line error (its `gdc: error: ...` line), else its last line, else the status."""
  lines = [line.strip() for line in stderr.splitlines() if line.strip()]
  errors = [line for line in lines if line.startswith("gdc: error:")]
  if errors:
    return errors[-1].removeprefix("gdc: error: ")
  return lines[-1] if lines else f"exit status {returncode}"


# ----------------------------------------------------------------------------
# What to restore


def _upstream_images(socket, seen):
  """The Image Texture nodes whose values reach `socket` (reroutes and other nodes followed,
  not group nodes, not vector inputs: those are coordinates, not heights)."""
  for link in socket.links:
    if link.is_muted or not link.is_valid:
      continue
    node = link.from_node
    if node.as_pointer() in seen:
      continue
    seen.add(node.as_pointer())
    if node.bl_idname == "ShaderNodeTexImage":
      if node.image is not None:
        yield node
    elif node.bl_idname != "ShaderNodeGroup" and not node.mute:
      for upstream in node.inputs:
        if upstream.is_linked and upstream.type != "VECTOR":
          yield from _upstream_images(upstream, seen)


def image_key(image):
  """The key of an image in bpy.data.images: (name, library path), None for a local one."""
  return (image.name, image.library.filepath if image.library else None)


def _check_local(owner, label):
  if owner.library is not None or getattr(owner, "override_library", None) is not None:
    raise Refusal(f"{label} is linked from a library: make it local first "
                  "(Object > Relations > Make Local)")


def height_map_uses(obj):
  """{image_key: [use, ...]} of obj: a use is ('node', material, node) or ('texture', texture).

  Raises:
    Refusal: a material or texture of a height map is linked from a library (not editable).
  """
  uses = {}

  def add(owner, image, use):
    _check_local(owner, _use_label(use))
    if use not in uses.setdefault(image_key(image), []):
      uses[image_key(image)].append(use)

  for slot in obj.material_slots:
    owner = slot.material
    if owner is None or not owner.use_nodes or owner.node_tree is None:
      continue
    seen = set()
    for node in owner.node_tree.nodes:
      if node.bl_idname in HEIGHT_NODES and not node.mute:
        height = node.inputs.get("Height")
        for image_node in _upstream_images(height, seen) if height else ():
          add(owner, image_node.image, ("node", owner.name, image_node.name))
  for modifier in obj.modifiers:
    owner = getattr(modifier, "texture", None) if modifier.type == "DISPLACE" else None
    if owner is not None and owner.type == "IMAGE" and owner.image is not None:
      add(owner, owner.image, ("texture", owner.name))
  return uses


def _use_label(use):
  return f"node '{use[2]}' of '{use[1]}'" if use[0] == "node" else f"texture '{use[1]}'"


def _file_bits(path):
  """Bits per channel from a PNG or JPEG header, else None (read by gdc)."""
  try:
    with open(path, "rb") as f:
      head = f.read(32)
  except OSError:
    return None
  if head.startswith(b"\x89PNG\r\n\x1a\n") and head[12:16] == b"IHDR":
    return 8 if head[25] == 3 else head[24]  # palette entries are 8-bit
  if head.startswith(b"\xff\xd8"):
    return 8  # 12-bit JPEG is refused by gdc
  return None


def _model_note(path, jpeg):
  """What `gdc restore --model auto` does with the file (gdc_jax.auto_model), from its header.

  gdc prints neither the model nor the bits it detected; the header tells
  the container's depth, gdc the effective one.
  """
  bits = _file_bits(path)
  if jpeg:
    return "JPEG, model jpeg"
  if bits == 8:
    return "8-bit, model default"
  if bits == 16:
    return "16-bit file, model bitdepth at its detected depth (above 10 bits: written through)"
  return f"{bits}-bit, model bitdepth" if bits else "model auto"


class Task:
  """One image to restore: where gdc reads it, where it writes it, who uses it."""

  def __init__(self, image_key, source, output, uses, note, copy_from=None):
    self.image_key = image_key
    self.image_name = image_key[0]
    self.source = source  # the file gdc reads (a temporary copy for copy_from)
    self.output = output
    self.uses = uses
    self.note = note
    self.copy_from = copy_from  # None, 'packed' or 'pixels': written to `source` first


def _writable(folder):
  """Whether a file can be created in folder (tried: permissions lie for root and for
  read-only file systems)."""
  try:
    with tempfile.TemporaryFile(dir=folder):
      return True
  except OSError:
    return False


def output_folder(chosen, image_file=None):
  """The folder of the EXRs: chosen, else the .blend's, else the image file's.

  Raises:
    Refusal: none, not a folder, or not writable.
  """
  if chosen:
    folder = bpy.path.abspath(chosen)
  elif bpy.data.filepath:
    folder = os.path.dirname(bpy.data.filepath)
  elif image_file:
    folder = os.path.dirname(image_file)
  else:
    raise Refusal("the .blend is not saved: save it, or choose an output folder")
  folder = os.path.normpath(folder)
  if not os.path.isdir(folder):
    raise Refusal(f"output folder '{folder}' does not exist: create it or choose another")
  if not _writable(folder):
    raise Refusal(f"output folder '{folder}' is read-only: choose another output folder")
  return folder


def plan(image, uses, chosen_folder, copy_packed, temp_dir):
  """The Task of one image, or a str saying why there is nothing to do.

  Raises:
    Refusal: an image that cannot be restored as it is.
  """
  name = image.name
  if image.source not in ("FILE", "GENERATED"):
    raise Refusal(f"'{name}' is a {image.source.lower()} image: only single images restore")
  path = os.path.normpath(bpy.path.abspath(image.filepath, library=image.library)) \
      if image.filepath else ""
  if image.file_format in FLOAT_FORMATS or path.lower().endswith(FLOAT_EXTENSIONS):
    return f"'{name}' is a float image already ({os.path.basename(path) or name}): nothing to do"
  copy_from = None
  if image.packed_file is not None:
    copy_from = "packed"
    if not copy_packed:
      raise Refusal(f"'{name}' is packed into the .blend: unpack it (File > External Data > "
                    "Unpack Resources), or turn on 'Copy packed images' to restore a copy")
  if image.source == "GENERATED" or image.is_dirty:
    copy_from = "pixels"
    if image.is_float:
      raise Refusal(f"'{name}' has unsaved float pixels: save it as a PNG first (Image > Save As)")
    if not copy_packed:
      raise Refusal(f"'{name}' has no file on disk (or unsaved changes): save it (Image > "
                    "Save As), or turn on 'Copy packed images' to restore a copy of its pixels")
  if copy_from is None and not os.path.isfile(path):
    raise Refusal(f"'{name}': its file '{path}' is missing: find it (File > External Data > "
                  "Find Missing Files)")
  stem = os.path.splitext(os.path.basename(path))[0] if path else bpy.path.clean_name(name)
  folder = output_folder(chosen_folder, None if copy_from else path)
  extension = (FORMAT_EXTENSIONS.get(image.file_format, os.path.splitext(path)[1] or ".png")
               if copy_from == "packed" else ".png")
  source = os.path.join(temp_dir, stem + extension) if copy_from else path
  jpeg = (copy_from != "pixels" and image.file_format == "JPEG")
  note = _model_note(path, jpeg) if copy_from is None else (
      "JPEG, model jpeg" if jpeg else "8-bit, model default" if not image.is_float else
      "model auto")
  return Task(image_key(image), source, os.path.join(folder, stem + SUFFIX), uses, note,
              copy_from)


def _write_copy(task):
  """Writes a packed or unsaved image to task.source, the file gdc reads."""
  image = bpy.data.images[task.image_key]
  if task.copy_from == "packed":
    with open(task.source, "wb") as f:
      f.write(image.packed_file.data)
    return
  width, height = image.size  # pixels of a byte image are its bytes / 255, as saved
  copy = bpy.data.images.new("gdc copy", width, height, alpha=True)
  try:
    copy.pixels[:] = image.pixels[:]
    copy.filepath_raw = task.source
    copy.file_format = "PNG"
    copy.save()
  finally:
    bpy.data.images.remove(copy)


# ----------------------------------------------------------------------------
# Running gdc, one image at a time


class Run:
  """The gdc processes of some Tasks, one at a time; cleans up after itself on failure."""

  def __init__(self, gdc, tasks, temp_dir):
    self.gdc, self.tasks, self.temp_dir = gdc, tasks, temp_dir
    self.index, self.process, self.stderr = 0, None, None
    self.created = []  # outputs that did not exist before this run
    self.warnings = []

  def start(self):
    task = self.tasks[self.index]
    if task.copy_from:
      _write_copy(task)
    if not os.path.exists(task.output):
      self.created.append(task.output)
    self.stderr = tempfile.TemporaryFile(dir=self.temp_dir)
    argv = [self.gdc, "restore", task.source, "-o", task.output, "--units", "fraction", "--quiet"]
    try:
      self.process = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                      stderr=self.stderr, env=_environment(),
                                      creationflags=getattr(subprocess, "CREATE_NO_WINDOW", 0))
    except OSError as e:
      raise Refusal(f"cannot run gdc '{self.gdc}': {e.strerror or e}") from e

  def poll(self):
    """True when all are done; raises Refusal when one failed."""
    if self.process is None:
      self.start()
    returncode = self.process.poll()
    if returncode is None:
      return False
    self.process = None
    self.stderr.seek(0)
    stderr = self.stderr.read().decode("utf-8", "replace")
    self.stderr.close()
    task = self.tasks[self.index]
    if returncode != 0:
      raise Refusal(f"gdc failed on '{task.image_name}': {_gdc_message(stderr, returncode)}")
    if not os.path.isfile(task.output):
      raise Refusal(f"gdc wrote no '{task.output}' for '{task.image_name}'")
    self.warnings += [line.strip() for line in stderr.splitlines()
                      if line.startswith("gdc: warning:")]
    self.index += 1
    return self.index == len(self.tasks)

  def abort(self):
    """Stops gdc and removes the outputs this run created."""
    if self.process is not None:
      self.process.kill()
      self.process.wait()
      self.process = None
    for path in self.created:
      if os.path.exists(path):
        os.remove(path)


def load_restored(path, source_name):
  """The EXR at path as a Non-Color image (reloaded if already loaded)."""
  image = bpy.data.images.load(path, check_existing=True)
  image.reload()
  image.colorspace_settings.name = "Non-Color"
  image["gdc_source"] = source_name  # the image it restores, to switch back to
  if bpy.data.filepath:
    try:
      image.filepath = bpy.path.relpath(path)
    except ValueError:  # another drive (Windows): keep the absolute path
      pass
  return image


def target(use):
  """The node or texture of a use (local: linked ones were refused), whose .image is swapped.

  Raises:
    Refusal: it is gone (deleted while gdc ran).
  """
  if use[0] == "node":
    material = bpy.data.materials.get((use[1], None))
    tree = material.node_tree if material is not None else None
    found = tree.nodes.get(use[2]) if tree is not None else None
  else:
    found = bpy.data.textures.get((use[1], None))
  if found is None:
    raise Refusal(f"{_use_label(use)} is gone; nothing was swapped")
  return found


def swap(tasks):
  """Swaps every task's EXR into its uses, all or none; returns {image key: EXR image}.

  Raises:
    Refusal: a use or an original image vanished while gdc ran (nothing swapped).
  """
  targets = [(task, target(use)) for task in tasks for use in task.uses]
  originals = []
  for task in tasks:
    original = bpy.data.images.get(task.image_key)
    if original is None:
      raise Refusal(f"'{task.image_name}' is gone; nothing was swapped")
    originals.append(original)
  existing = {image.as_pointer() for image in bpy.data.images}
  loaded = {}
  try:
    for task in tasks:
      loaded[task.image_key] = load_restored(task.output, task.image_name)
  except RuntimeError as e:  # an unreadable EXR: remove the images this loaded
    for image in loaded.values():
      if image.as_pointer() not in existing:
        bpy.data.images.remove(image)
    raise Refusal(f"Blender cannot read the restored EXR: {e}") from e
  for task, owner in targets:
    owner.image = loaded[task.image_key]
  for original in originals:
    if original.library is None:
      original.use_fake_user = True  # kept in the .blend, to switch back
  return loaded


# ----------------------------------------------------------------------------
# Operators


def _preferences(context):
  addon = context.preferences.addons.get(__name__)
  return addon.preferences if addon else None


def _gdc_setting(context):
  preferences = _preferences(context)
  return preferences.gdc_path if preferences else ""


def _status(context, text):
  workspace = getattr(context, "workspace", None)
  if workspace is not None:
    workspace.status_text_set(text)


class _GdcOperator:
  """Shared by the operators: gdc runs modal in the UI (status bar, Esc) and blocking in the
  background; any failure is reported in one line and leaves the file as it was."""

  def _begin(self, context):
    """Plans the work; returns the Run, or None (nothing to do, reported)."""
    raise NotImplementedError

  def _finish(self, context, run):
    raise NotImplementedError

  def _guarded(self, context, step):
    try:
      return step(context)
    except Refusal as e:
      self._stop(context)
      self.report({"ERROR"}, f"GDC: {e}")
    except Exception as e:  # pylint: disable=broad-except  (never a traceback dialog)
      self._stop(context)
      traceback.print_exc()
      self.report({"ERROR"}, f"GDC: unexpected {type(e).__name__}: {e} (nothing was changed; "
                             "the console has the traceback)")
    return {"CANCELLED"}

  def _stop(self, context):
    run = getattr(self, "_run", None)
    if run is not None:
      run.abort()
    self._cleanup(context)

  def _cleanup(self, context):
    timer = getattr(self, "_timer", None)
    if timer is not None:
      context.window_manager.event_timer_remove(timer)
      self._timer = None
      context.window_manager.progress_end()
    _status(context, None)
    temp_dir = getattr(self, "_temp_dir", None)
    if temp_dir is not None:
      shutil.rmtree(temp_dir, ignore_errors=True)
      self._temp_dir = None
    self._run = None

  def _plan(self, context):
    self._timer = None
    self._temp_dir = tempfile.mkdtemp(prefix="gdc_blender_")
    self._run = self._begin(context)
    return self._run

  def _say_progress(self, context):
    run = self._run
    task = run.tasks[run.index]
    _status(context, f"GDC: restoring {run.index + 1} of {len(run.tasks)}: '{task.image_name}' "
                     f"({task.note}) - Esc cancels")
    if self._timer is not None:
      context.window_manager.progress_update(run.index)

  def _done(self, context):
    run = self._run
    for warning in run.warnings:
      self.report({"WARNING"}, f"GDC: {warning.removeprefix('gdc: warning: ')}")
    self._finish(context, run)
    self._run = None
    self._cleanup(context)
    return {"FINISHED"}

  def _run_blocking(self, context):
    if self._plan(context) is None:
      self._cleanup(context)
      return {"CANCELLED"}
    while not self._run.poll():
      self._say_progress(context)
      if self._run.process is not None:
        self._run.process.wait()
    return self._done(context)

  def _start_modal(self, context):
    if self._plan(context) is None:
      self._cleanup(context)
      return {"CANCELLED"}
    wm = context.window_manager
    self._timer = wm.event_timer_add(POLL_SECONDS, window=context.window)
    wm.progress_begin(0, len(self._run.tasks))
    self._say_progress(context)
    wm.modal_handler_add(self)
    return {"RUNNING_MODAL"}

  def _modal_step(self, context, event):
    if event.type == "ESC":
      self._stop(context)
      self.report({"WARNING"}, "GDC: cancelled; nothing was changed")
      return {"CANCELLED"}
    if event.type != "TIMER":
      return {"PASS_THROUGH"}
    index = self._run.index
    if self._run.poll():
      return self._done(context)
    if self._run.index != index:
      self._say_progress(context)
    return {"RUNNING_MODAL"}

  def modal(self, context, event):
    return self._guarded(context, lambda c: self._modal_step(c, event))

  def cancel(self, context):
    self._stop(context)


class GDC_OT_restore_height_maps(_GdcOperator, bpy.types.Operator):
  """Restore the active object's 8-bit height maps (displacement, bump, Displace modifiers)
  to float EXRs without terraces, and swap them in"""

  bl_idname = "gdc.restore_height_maps"
  bl_label = "Restore Height Maps (GDC)"
  bl_options = {"REGISTER", "UNDO"}

  directory: StringProperty(
      name="Output folder", subtype="DIR_PATH", default="",
      description="Where <name>_gdc.exr go (empty: beside the .blend, else beside the image)")
  copy_packed: BoolProperty(
      name="Copy packed images", default=False,
      description="Restore a temporary copy of packed or unsaved images (the image stays packed)")

  @classmethod
  def poll(cls, context):
    return context.active_object is not None

  def _begin(self, context):
    obj = context.active_object
    uses = height_map_uses(obj)
    if not uses:
      raise Refusal(f"'{obj.name}' has no Image Texture feeding a Displacement or Bump node, "
                    "and no Displace modifier with an image texture")
    tasks, outputs = [], {}
    for key, image_uses in uses.items():
      image_name = key[0]
      task = plan(bpy.data.images[key], image_uses, self.directory, self.copy_packed,
                  self._temp_dir)
      if isinstance(task, str):
        self.report({"INFO"}, f"GDC: {task}")
        continue
      if task.output in outputs:
        raise Refusal(f"'{image_name}' and '{outputs[task.output]}' would both restore to "
                      f"'{task.output}': rename one of their files")
      outputs[task.output] = image_name
      tasks.append(task)
    if not tasks:
      self.report({"INFO"}, f"GDC: '{obj.name}': nothing to restore")
      return None
    return Run(find_gdc(_gdc_setting(context)), tasks, self._temp_dir)

  def _finish(self, context, run):
    loaded = swap(run.tasks)
    for task in run.tasks:
      uses = ", ".join(_use_label(use) for use in task.uses)
      self.report({"INFO"}, f"GDC: restored '{task.image_name}' ({task.note}) to "
                            f"'{loaded[task.image_key].name}' in {uses}")

  def invoke(self, context, event):
    return self._guarded(context, self._start_modal)

  def execute(self, context):
    return self._guarded(context, self._run_blocking)


class GDC_OT_import_restored_terrain(_GdcOperator, bpy.types.Operator, ImportHelper):
  """Import an 8-bit height map as a plane displaced by its restored EXR"""

  bl_idname = "gdc.import_restored_terrain"
  bl_label = "Height Map as Restored Terrain (GDC)"
  bl_options = {"REGISTER", "UNDO"}

  filter_glob: StringProperty(default="*.png;*.tif;*.tiff;*.bmp;*.jpg;*.jpeg", options={"HIDDEN"})
  size: FloatProperty(name="Size", default=2.0, min=1e-6, soft_max=1000.0, unit="LENGTH",
                      description="Length of the plane's longer side")
  strength: FloatProperty(name="Strength", default=0.2, soft_min=-10.0, soft_max=10.0,
                          unit="LENGTH", description="Height of the white level (full scale)")
  resolution: IntProperty(name="Resolution", default=256, min=1, max=4096,
                          description="Grid quads along the longer side (at most the image's "
                                      "pixels)")
  output_folder: StringProperty(
      name="Output folder", subtype="DIR_PATH", default="",
      description="Where <name>_gdc.exr goes (empty: beside the .blend, else beside the image)")

  def _begin(self, context):
    path = os.path.normpath(bpy.path.abspath(self.filepath))
    name = os.path.basename(path)
    if not os.path.isfile(path):
      raise Refusal(f"'{path}' is not a file")
    if path.lower().endswith(FLOAT_EXTENSIONS):
      raise Refusal(f"'{name}' is a float height map already: nothing to restore (a Displace "
                    "modifier reads it as it is)")
    folder = output_folder(self.output_folder, path)
    stem = os.path.splitext(name)[0]
    note = _model_note(path, path.lower().endswith((".jpg", ".jpeg")))
    task = Task((name, None), path, os.path.join(folder, stem + SUFFIX), [], note)
    return Run(find_gdc(_gdc_setting(context)), [task], self._temp_dir)

  def _finish(self, context, run):
    task = run.tasks[0]
    image = load_restored(task.output, task.image_name)
    obj = make_terrain(context, os.path.splitext(task.image_name)[0], image, self.size,
                       self.strength, self.resolution)
    self.report({"INFO"}, f"GDC: restored '{task.image_name}' ({task.note}) to '{image.name}' "
                          f"and displaced '{obj.name}' by it")

  def invoke(self, context, event):
    context.window_manager.fileselect_add(self)
    return {"RUNNING_MODAL"}

  def execute(self, context):
    interactive = context.window is not None and not bpy.app.background
    return self._guarded(context, self._start_modal if interactive else self._run_blocking)


def make_terrain(context, name, image, size, strength, resolution):
  """A grid plane (longer side `size`, UVs over the image) with a Displace modifier on image."""
  width, height = image.size
  along = min(resolution, max(width, height))
  x_quads = max(1, round(along * width / max(width, height)))
  y_quads = max(1, round(along * height / max(width, height)))
  mesh = bpy.data.meshes.new(name)
  bm = bmesh.new()
  try:
    bmesh.ops.create_grid(bm, x_segments=x_quads, y_segments=y_quads, size=0.5, calc_uvs=True)
    sx, sy = size * width / max(width, height), size * height / max(width, height)
    bmesh.ops.scale(bm, vec=(sx, sy, 1.0), verts=bm.verts)
    for face in bm.faces:
      face.smooth = True
    bm.to_mesh(mesh)
  finally:
    bm.free()
  obj = bpy.data.objects.new(name, mesh)
  context.collection.objects.link(obj)
  texture = bpy.data.textures.new(image.name, "IMAGE")
  texture.image = image
  texture.extension = "EXTEND"
  modifier = obj.modifiers.new("GDC Displace", "DISPLACE")
  modifier.texture = texture
  modifier.texture_coords = "UV"
  modifier.mid_level = 0.0
  modifier.strength = strength
  for other in context.view_layer.objects:
    other.select_set(False)
  obj.select_set(True)
  context.view_layer.objects.active = obj
  return obj


# ----------------------------------------------------------------------------
# Preferences and UI


class GDC_AddonPreferences(bpy.types.AddonPreferences):
  bl_idname = __name__

  gdc_path: StringProperty(
      name="gdc command", subtype="FILE_PATH", default="",
      description="Path of the gdc command (empty: the one that wrote this add-on, else the PATH)")

  def draw(self, context):
    layout = self.layout
    layout.prop(self, "gdc_path")
    try:
      layout.label(text=f"Runs: {find_gdc(self.gdc_path)}", icon="CHECKMARK")
    except Refusal as e:
      layout.label(text=str(e), icon="ERROR")


class GDC_Settings(bpy.types.PropertyGroup):
  directory: StringProperty(
      name="Output folder", subtype="DIR_PATH", default="",
      description="Where <name>_gdc.exr go (empty: beside the .blend, else beside the image)")
  copy_packed: BoolProperty(
      name="Copy packed images", default=False,
      description="Restore a temporary copy of packed or unsaved images")


class GDC_PT_panel(bpy.types.Panel):
  bl_label = "GDC Height Maps"
  bl_space_type = "VIEW_3D"
  bl_region_type = "UI"
  bl_category = "GDC"

  def draw(self, context):
    layout = self.layout
    settings = context.scene.gdc_restore
    layout.prop(settings, "directory")
    layout.prop(settings, "copy_packed")
    op = layout.operator(GDC_OT_restore_height_maps.bl_idname, icon="MOD_DISPLACE")
    op.directory, op.copy_packed = settings.directory, settings.copy_packed
    layout.operator(GDC_OT_import_restored_terrain.bl_idname, icon="IMPORT")


def _object_menu(self, context):
  self.layout.operator(GDC_OT_restore_height_maps.bl_idname, icon="MOD_DISPLACE")


def _import_menu(self, context):
  self.layout.operator(GDC_OT_import_restored_terrain.bl_idname, text="Height Map as Restored "
                       "Terrain (GDC)")


CLASSES = (GDC_AddonPreferences, GDC_Settings, GDC_OT_restore_height_maps,
           GDC_OT_import_restored_terrain, GDC_PT_panel)


def register():
  for cls in CLASSES:
    bpy.utils.register_class(cls)
  bpy.types.Scene.gdc_restore = PointerProperty(type=GDC_Settings)
  bpy.types.VIEW3D_MT_object.append(_object_menu)
  bpy.types.TOPBAR_MT_file_import.append(_import_menu)


def unregister():
  bpy.types.TOPBAR_MT_file_import.remove(_import_menu)
  bpy.types.VIEW3D_MT_object.remove(_object_menu)
  del bpy.types.Scene.gdc_restore
  for cls in reversed(CLASSES):
    bpy.utils.unregister_class(cls)
