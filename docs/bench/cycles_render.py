"""Cycles (Blender as a Python module) render of a plant OBJ under a lat-long HDR sky: the speed
side of "why Mitsuba and not Cycles" (docs/accuracy/ground-truth.md).

Not part of plantbake and not importable from it: bpy 5.0 needs numpy < 2, plantbake's
OpenImageIO needs numpy >= 2, so this runs in a separate environment:

    python3 -m venv /tmp/bpyenv && /tmp/bpyenv/bin/pip install bpy
    /tmp/bpyenv/bin/python docs/bench/cycles_render.py PLANT.obj SKY.exr OUT.exr SPP SEED

It imports the OBJ with Blender's own importer (its default Principled materials, alpha clip),
no leaf transmitter and no camera/bounce split: the same geometry, sky and framing as
`plantbake reference --camera orbit:0,10` (equal coverage), not the same light model, so it
compares render time at equal samples and the noise between two seeds, not the image.
"""
import sys, time, math
import bpy
obj, sky, out, spp, seed = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5])
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.wm.obj_import(filepath=obj, forward_axis='NEGATIVE_Z', up_axis='Y')
objs = [o for o in bpy.context.scene.objects if o.type == 'MESH']
# alpha-cut leaves: Principled BSDF alpha from the texture's alpha (the importer wires map_d)
for o in objs:
    for slot in o.material_slots:
        m = slot.material
        if m is None:
            continue
        m.blend_method = 'CLIP' if hasattr(m, 'blend_method') else None
sc = bpy.context.scene
sc.render.engine = 'CYCLES'
sc.cycles.device = 'CPU'
sc.cycles.samples = spp
sc.cycles.seed = seed
sc.cycles.use_denoising = False
sc.cycles.use_adaptive_sampling = False
sc.cycles.transparent_max_bounces = 64
sc.cycles.max_bounces = 12
sc.render.threads_mode = 'FIXED'
sc.render.threads = 2
sc.render.resolution_x = sc.render.resolution_y = 256
sc.render.film_transparent = True
sc.render.image_settings.file_format = 'OPEN_EXR'
sc.render.image_settings.color_mode = 'RGBA'
world = bpy.data.worlds.new("sky"); sc.world = world; world.use_nodes = True
nt = world.node_tree
env = nt.nodes.new('ShaderNodeTexEnvironment'); env.image = bpy.data.images.load(sky)
nt.links.new(env.outputs['Color'], nt.nodes['Background'].inputs['Color'])
# camera: orbit azimuth 0, elevation 10, framing the bounding box
import mathutils
pts = [o.matrix_world @ mathutils.Vector(c) for o in objs for c in o.bound_box]
lo = mathutils.Vector([min(p[i] for p in pts) for i in range(3)]); hi = mathutils.Vector([max(p[i] for p in pts) for i in range(3)])
c = (lo + hi) / 2; r = (hi - lo).length / 2
cam = bpy.data.cameras.new("cam"); cam.angle = math.radians(40)
co = bpy.data.objects.new("cam", cam); sc.collection.objects.link(co); sc.camera = co
d = r / math.sin(cam.angle / 2) * 1.05
el = math.radians(10)
co.location = c + mathutils.Vector((0, -d * math.cos(el), d * math.sin(el)))
co.rotation_euler = (c - co.location).to_track_quat('-Z', 'Y').to_euler()
sc.render.filepath = out
t = time.time(); bpy.ops.render.render(write_still=True); print("RENDER_SECONDS", round(time.time() - t, 2))
