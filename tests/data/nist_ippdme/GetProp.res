00001 &
\\
00001 %
\\
00005 &
\\
00005 %
\\
00007 &
\\
00007 %
\\
00010 &
\\
00010 # Tool.Name("Probe1")
\\
00010 %
\\
00020 &
\\
00020 # FoundTool.Name("RefTool"), FoundTool.Id("123")
\\
00020 %
\\
00030 &
\\
00030 # Tool.GoToPar.Speed(30.32)
\\
00030 %
\\
00040 &
\\
00040 # Tool.PtMeasPar.Accel(809.0), Tool.PtMeasPar.Accel.Max(3000)
\\
00040 %
\\
00050 &
\\
00050 # Tool.GoToPar.Accel.Act(1200.0), Tool.Name("Probe1")
\\
00050 %
\\
00060 &
\\
00060 # Tool.PtMeasPar.Approach(10), Tool.PtMeasPar.Retract(10), Tool.PtMeasPar.Search(20.0)
\\
00060 %
\\
00070 &
\\
00070 # Tool.Alignment(0.0, 0.6, 0.8)
\\
00070 %
\\
00080 &
\\
00080 # Tool.Alignment(0.8, 0.6, 0.0, 0.0, 0.0, 1.0)
\\
00080 %
\\
00090 &
\\
00090 # Tool.CollisionVolume(OBB,150,10,530,50,50,500, 1,0,0, 0,1,0, 0,0,1)
\\
00090 %
\\
00100 &
\\
00100 # Tool.CollisionVolume(OBB,150,10,530, 50,50,500, 1,0,0, 0,1,0, 0,0,1, OBB,300,35,225, 40,40,400, 0,1,0, 1,0,0, 0,0,1), Tool.Name("Probe1")
\\
00100 %
\\
00110 &
\\
00110 # FoundTool.GoToPar.Speed.Def(25.0), Tool.PtMeasPar.Approach.Def(10.0)
\\
00110 %
\\
00120 &
\\
00120 # Tool.CollisionVolume(), Tool.PtMeasPar.Approach.Def(10.0)
\\
00120 %
\\
09999 &
\\
09999 %
\\
:
:
