"""``asyncevgs bench``: every method on every scene, through ``asyncevgs run``, into tables and a report.

::

    OUT/
      bench.json                 the configuration and, per (scene, method), its run's state
      runs/<scene>/<method>/     an 'asyncevgs run' folder per (scene, method)
      poses/<scene>/<backend>/   e2v + poses only ('run ... until poses') for every further --pose-backend
      scenes/<name>/             scenes the bench simulates itself (--resolution-row)
      report.md, report.json     the tables (methods, ablations, pose registration, resolution row)
      report.html, report_files/ the HTML report and its images

Modules: :mod:`.run` validates, plans and collects, :mod:`.jobs` holds the units of work and the local
loop (:mod:`.ray_exec` runs them as Ray tasks),
:mod:`.tables` turns results into tables (pure), :mod:`.html` draws the report, :mod:`.cli` wires the
command.
"""
