# The pipeline's stages and which of them read another stage's outputs.
#
# Included by the Makefile, and read by pipeline/stage.py, which refuses a
# stage that reads another stage's outputs without saying so here. The
# dependency files in build/deps know the rest only after a first run; these
# lines order the stages on a clean tree, so that `make -j` builds it.
#
#   <stage>_READS := <stages whose outputs it reads>

STAGES := diagrams ch2_models conversions energy_passive energy_active ch4_tuning rig_runs rig_frf \
          rig_tuning rig_bias \
          rig_torque forensics hypothesis_map

energy_passive_READS := conversions
energy_active_READS := conversions energy_passive
rig_frf_READS := rig_runs
rig_torque_READS := rig_runs
ch4_tuning_READS := conversions energy_passive
forensics_READS := conversions energy_passive energy_active ch4_tuning
hypothesis_map_READS := energy_passive
