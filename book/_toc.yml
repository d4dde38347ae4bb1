# Table of contents (Jupyter Book 1.x, sphinx-external-toc).
format: jb-book
root: 00_introduction
chapters:
  - file: 01_world_and_camera
  - file: 02_entropy_and_reward
  - file: 03_environment
  - file: 04_ddpg
  - file: 05_training
  - file: 06_gradcam
  - file: 07_full_training
  - file: 08_physical_patrol
  - file: 09_physical_ddpg
  - file: 10_physical_explanation
  - file: bibliography
