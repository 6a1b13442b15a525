"""Properties ▸ World ▸ Halo: the main panel (bake), and Populations, Sun and Quality sub-panels."""

import bpy

from .ops import bake_problem


class HALO_UL_populations(bpy.types.UIList):
    """The World's crystal populations"""

    bl_idname = "HALO_UL_populations"

    def draw_item(self, context, layout, data, item, icon, active_data, active_propname, index):
        row = layout.row(align=True)
        row.prop(item, "enabled", text="")
        row.prop(item, "name", text="", emboss=False)
        row.prop(item, "orientation", text="")
        row.prop(item, "weight", text="")


class HALO_PT_world_halo(bpy.types.Panel):
    """Ice-crystal halo: bake and look"""

    bl_idname = "HALO_PT_world_halo"
    bl_label = "Halo"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "world"

    @classmethod
    def poll(cls, context):
        return getattr(context, "world", None) is not None

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        settings = context.world.halo
        row = layout.row(align=True)
        row.scale_y = 1.4
        row.operator("halo.bake", icon="RENDER_STILL")
        row.operator("halo.remove", text="", icon="X")
        problem = bake_problem(context.scene)
        if problem:
            layout.label(text=problem, icon="ERROR")
        elif settings.bake_method:
            if settings.is_stale:
                layout.label(text="Stale: the sun elevation changed, bake again", icon="ERROR")
            else:
                layout.label(text=f"Baked: {settings.bake_info}", icon="CHECKMARK")
        layout.prop(settings, "strength")
        layout.prop(settings, "camera_only")


class _HaloSubPanel:
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "world"
    bl_parent_id = "HALO_PT_world_halo"

    @classmethod
    def poll(cls, context):
        return getattr(context, "world", None) is not None


class HALO_PT_world_halo_populations(_HaloSubPanel, bpy.types.Panel):
    """Crystal populations"""

    bl_idname = "HALO_PT_world_halo_populations"
    bl_label = "Crystals"

    def draw(self, context):
        layout = self.layout
        settings = context.world.halo
        layout.operator_menu_enum("halo.preset", "preset", text="Presets", icon="PRESET")
        row = layout.row()
        row.template_list("HALO_UL_populations", "", settings, "populations", settings, "active_population_index", rows=3)
        col = row.column(align=True)
        col.operator("halo.population_add", text="", icon="ADD")
        col.operator("halo.population_remove", text="", icon="REMOVE")
        col.separator()
        col.operator("halo.population_move", text="", icon="TRIA_UP").direction = "UP"
        col.operator("halo.population_move", text="", icon="TRIA_DOWN").direction = "DOWN"
        if not settings.initialised and len(settings.populations) == 0:
            layout.label(text="Defaults: random columns (22° + 46°)", icon="INFO")
        if not 0 <= settings.active_population_index < len(settings.populations):
            return
        pop = settings.populations[settings.active_population_index]
        layout.use_property_split = True
        layout.use_property_decorate = False
        col = layout.column()
        col.prop(pop, "aspect")
        col.prop(pop, "orientation")
        if pop.orientation in {"plate", "column", "parry", "lowitz"}:
            col.prop(pop, "tilt_sigma")
        if pop.orientation == "axes":
            for axis in ("axis_x", "axis_y", "axis_z"):
                law = getattr(pop, axis)
                box = col.box()
                box.prop(law, "dist", text=pop.bl_rna.properties[axis].name)
                if law.dist == "normal":
                    box.prop(law, "mean")
                    box.prop(law, "sigma")
        col.prop(pop, "weight")


class HALO_PT_world_halo_sun(_HaloSubPanel, bpy.types.Panel):
    """Where the sun comes from"""

    bl_idname = "HALO_PT_world_halo_sun"
    bl_label = "Sun"

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        settings = context.world.halo
        layout.prop(settings, "sun_source")
        if settings.sun_source != "MANUAL":
            layout.prop(settings, "bake_animation")
            row = layout.row()
            row.enabled = settings.bake_animation
            row.prop(settings, "elevation_step")
        if settings.sun_source == "LAMP":
            layout.prop(settings, "sun_object")
        elif settings.sun_source == "MANUAL":
            col = layout.column()
            col.prop(settings, "sun_elevation")
            col.prop(settings, "sun_azimuth")
            col.prop(settings, "sun_irradiance")
            col.prop(settings, "sun_disk_diameter")


class HALO_PT_world_halo_quality(_HaloSubPanel, bpy.types.Panel):
    """Colour and quality of the bake"""

    bl_idname = "HALO_PT_world_halo_quality"
    bl_label = "Quality"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        settings = context.world.halo
        layout.prop(settings, "quality")
        auto = settings.quality == "AUTO"
        if auto:
            layout.prop(settings, "tolerance")
        layout.prop(settings, "integrator")
        layout.prop(settings, "spectral")
        row = layout.row()
        row.enabled = settings.spectral and not auto  # Auto picks the wavelength count
        row.prop(settings, "wavelength_count")
        layout.prop(settings, "auto_rebake")


classes = (HALO_UL_populations, HALO_PT_world_halo, HALO_PT_world_halo_populations, HALO_PT_world_halo_sun, HALO_PT_world_halo_quality)
