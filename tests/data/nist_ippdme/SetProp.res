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
00010 %
\\
00015 &
\\
00015 # Tool.PtMeasPar.Accel(54.20000)
\\
00015 %
\\
00020 &
\\
00020 %
\\
00025 &
\\
00025 # Tool.PtMeasPar.Accel.Act(6.42000)
\\
00025 %
\\
00030 &
\\
00030 %
\\
00035 &
\\
00035 # Tool.PtMeasPar.Speed(1.45000)
\\
00035 %
\\
00040 &
\\
00040 %
\\
00045 &
\\
00045 # Tool.PtMeasPar.Speed.Act(1.55000)
\\
00045 %
\\
00050 &
\\
00050 %
\\
00055 &
\\
00055 # Tool.PtMeasPar.Approach(2.77000)
\\
00055 %
\\
00060 &
\\
00060 %
\\
00065 &
\\
00065 # Tool.PtMeasPar.Approach.Act(3.77000)
\\
00065 %
\\
00070 &
\\
00070 %
\\
00075 &
\\
00075 # Tool.PtMeasPar.Retract(2.09000)
\\
00075 %
\\
00080 &
\\
00080 %
\\
00085 &
\\
00085 # Tool.PtMeasPar.Retract.Act(3.09000)
\\
00085 %
\\
00090 &
\\
00090 %
\\
00095 &
\\
00095 # Tool.PtMeasPar.Search(1.50800)
\\
00095 %
\\
00100 &
\\
00100 %
\\
00105 &
\\
00105 # Tool.PtMeasPar.Search.Act(2.50800)
\\
00105 %
\\
00110 &
\\
00110 %
\\
00115 &
\\
00115 # Tool.GoToPar.Accel(54.20000)
\\
00115 %
\\
00120 &
\\
00120 %
\\
00125 &
\\
00125 # Tool.GoToPar.Accel.Act(64.20000)
\\
00125 %
\\
00130 &
\\
00130 %
\\
00135 &
\\
00135 # Tool.GoToPar.Speed(5.45000)
\\
00135 %
\\
00140 &
\\
00140 %
\\
00145 &
\\
00145 # Tool.GoToPar.Speed.Act(5.55000)
\\
00145 %
\\
00150 &
\\
00150 %
\\
00155 &
\\
00155 # FoundTool.PtMeasPar.Accel(54.20000)
\\
00155 %
\\
00160 &
\\
00160 %
\\
00165 &
\\
00165 # FoundTool.PtMeasPar.Accel.Act(64.20000)
\\
00165 %
\\
00170 &
\\
00170 %
\\
00175 &
\\
00175 # FoundTool.PtMeasPar.Speed(2.45000)
\\
00175 %
\\
00180 &
\\
00180 %
\\
00185 &
\\
00185 # FoundTool.PtMeasPar.Speed.Act(2.55000)
\\
00185 %
\\
00190 &
\\
00190 %
\\
00195 &
\\
00195 # FoundTool.PtMeasPar.Approach(2.77000)
\\
00195 %
\\
00200 &
\\
00200 %
\\
00205 &
\\
00205 # FoundTool.PtMeasPar.Approach.Act(3.77000)
\\
00205 %
\\
00210 &
\\
00210 %
\\
00215 &
\\
00215 # FoundTool.PtMeasPar.Retract(2.09000)
\\
00215 %
\\
00220 &
\\
00220 %
\\
00225 &
\\
00225 # FoundTool.PtMeasPar.Retract.Act(3.09000)
\\
00225 %
\\
00230 &
\\
00230 %
\\
00235 &
\\
00235 # FoundTool.PtMeasPar.Search(1.50800)
\\
00235 %
\\
00240 &
\\
00240 %
\\
00245 &
\\
00245 # FoundTool.PtMeasPar.Search.Act(2.50800)
\\
00245 %
\\
00250 &
\\
00250 %
\\
00255 &
\\
00255 # FoundTool.GoToPar.Accel(54.20000)
\\
00255 %
\\
00260 &
\\
00260 %
\\
00265 &
\\
00265 # FoundTool.GoToPar.Accel.Act(64.20000)
\\
00265 %
\\
00270 &
\\
00270 %
\\
00275 &
\\
00275 # FoundTool.GoToPar.Speed(6.45000)
\\
00275 %
\\
00280 &
\\
00280 %
\\
00285 &
\\
00285 # FoundTool.GoToPar.Speed.Act(6.55000)
\\
00285 %
\\
00290 &
\\
00290 %
\\
00295 &
\\
00295 # FoundTool.GoToPar.Speed(7.45000), FoundTool.PtMeasPar.Speed(3.45000)
\\
00295 %
\\
00300 &
\\
00300 %
\\
00305 &
\\
00305 # Tool.PtMeasPar.Approach(2.77000), Tool.PtMeasPar.Retract(2.09000), Tool.PtMeasPar.Search(1.50800)
\\
00305 %
\\
09999 &
\\
09999 %
\\
:
:
